"""Certified ultimate |e1| bounds for candidate gains: a step-1 claim per scenario, proved soundly.

For each scenario the claim is the one of ``studies/generate_claims.py`` (claim (a')), written for
the candidate gains: ``V1 = s1^2/2`` decreases outside ``{V1 <= level}`` for all
``|d1~| <= D`` and ``|e3| <= E``, on the step-1 error dynamics (the verifier checks that reduction
against the controller's own expressions). Its inputs come from:

* ``D``: the ESO error bound ``(3/omega_e) sup|d1'|`` of the scenario's load (proven,
  :func:`ehopt.observer.error_bound`), plus, when noise is modelled, the ESO's response to bounded
  sensor noise (L1 norms below, exact) -- that part assumes the noise bounded by its peak factor;
* ``E``: 1.5 x the largest |e3| of the fine simulation of the candidate gains -- **from
  simulation**, an assumption the certificate states.

The level is ``(1.1 r)^2 / 2`` with ``mu r + (2/pi) eta1 atan(K1 r) = D + E/m``; the e1 bound is
:func:`ehopt.verify.bounds.e1_bound` of the certified claim, i.e. ``sqrt(2 level)/(c_e1 + k1)``,
plus the position-noise peak when noise is modelled (the law sees the measured error).

**Over a parameter box** (``certify(..., box={field: (lo, hi)})``, issue 13 point 4) the true
plant may be any plant of the box while the controller keeps the nominal model. The ESO then
estimates ``d1_eff = x2' - (x3/m - f1)`` (nominal m, f1), and ``d1_eff = f/m + (1 - m_t/m) v' +
((B - B_t) v + (A_f - A_ft) tanh(v/v_f))/m`` (proven exactly by the verifier): s1' keeps the
*nominal* mass, and the true mass, damping and friction enter only through the ESO error, as
claim inputs ``true_mass`` in its box times ``acc_f = G v'`` (``G`` the ESO's error filter,
``|G x| <= min(2 sup|x|, (3/w) sup|x'|)``), and likewise ``vel_f = G v`` and ``fric_f = G
tanh(v/v_f)`` (``|fric_f| <= 2``: proven). The pressure-equation parameters (bulk modulus,
leakage, valve gain, pressures, volumes) enter neither s1' nor D: only e3 and the signals.
``sup|v|``, ``sup|v'|`` and E come from simulation: the caller's runs and ``e3_max`` (its worst
plants) and the box's extreme plants simulated here (an assumption, stated in the result).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..observer import error_bound
from ..params import PlantParams
from ..records import Record, atomic_write_text, toml_dumps
from ..scenarios import Scenario
from ..verify.bounds import e1_bound
from ..verify.check import certificate_path, verify_claim
from ..verify.claims import claim_from_dict, load_claim
from ..verify.systems import MODEL_ERROR_INPUTS

__all__ = ["ESO_POSITION_NOISE_L1", "E3_FACTOR", "d1_bound", "s1_radius", "predicted_bound",
           "step1_claim", "CertifiedBound", "certify", "box_from_spread", "check_box",
           "box_plants", "signal_maxima", "box_inputs", "model_error_d1", "write_claims",
           "VELOCITY_FIELDS", "PRESSURE_FIELDS"]

VELOCITY_FIELDS = tuple(MODEL_ERROR_INPUTS)
"""Box fields of the velocity equation: claim inputs (true value, ESO-filtered signal)."""

PRESSURE_FIELDS = ("volume_1", "volume_2", "density", "bulk_modulus", "leakage",
                   "discharge_coefficient", "area_gradient", "spool_gain", "supply_pressure",
                   "return_pressure", "orifice_transition")
"""Box fields of the pressure equation only: they enter neither s1' nor the D bound, only e3
and the simulated signals (through the extreme plants simulated)."""

E3_FACTOR = 1.5
"""The claim's e3 input is this multiple of the fine simulation's max |e3| (an assumption)."""


def _position_noise_l1() -> float:
    """L1 norm of the impulse response of ``s^2/(s+1)^3`` (ESO: position noise -> d1_hat / w^2).

    ``h(tau) = exp(-tau)(1 - 2 tau + tau^2/2)`` has the primitive ``F = exp(-tau)(tau - tau^2/2)``
    and changes sign at ``tau = 2 -+ sqrt 2``.
    """
    F = lambda x: math.exp(-x) * (x - x * x / 2)  # noqa: E731
    a, b = 2 - math.sqrt(2), 2 + math.sqrt(2)
    return abs(F(a)) + abs(F(b) - F(a)) + abs(F(b))


ESO_POSITION_NOISE_L1 = _position_noise_l1()
"""``||h||_1`` with ``d1_hat = w^2 h * n_y`` (about 0.62); pressure noise enters through
``w^3/(s+w)^3``, whose impulse response is positive with L1 norm 1."""


def d1_bound(omega_e: float, scenario: Scenario, plant: PlantParams, noise=None) -> float:
    """Bound on |d1~| [m/s^2]: the load part, plus the noise part if ``noise`` is given."""
    D = error_bound(omega_e, scenario, plant.mass)
    if noise is not None:
        n_y = noise.peak_factor * noise.sigma_y
        n_p = noise.peak_factor * noise.sigma_p
        D += omega_e**2 * ESO_POSITION_NOISE_L1 * n_y + 2 * plant.area * n_p / plant.mass
    return D


def s1_radius(mu: float, eta1: float, K1: float, rhs: float) -> float:
    """r >= 0 with ``mu r + (2/pi) eta1 atan(K1 r) = rhs`` (bisection to the upper side)."""
    f = lambda r: mu * r + (2 / math.pi) * eta1 * math.atan(K1 * r) - rhs  # noqa: E731
    lo, hi = 0.0, max(rhs / max(mu, 1e-300), 1e-12)
    while f(hi) < 0:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return hi


def _up(x: float, digits: int = 3) -> float:
    """Round up to ``digits`` significant digits (claim inputs and levels must not shrink)."""
    if x == 0:
        return 0.0
    e = math.floor(math.log10(abs(x))) - digits + 1
    return math.ceil(x / 10**e) * 10**e


def _level(G: Record, D: float, E: float, mass: float, rounded: bool = True) -> float:
    r = s1_radius(G.mu, G.eta1, G.K1, D + E / mass)
    level = 0.5 * (1.1 * r) ** 2
    return _up(level) if rounded else level


def predicted_bound(G: Record, D: float, E: float, mass: float, noise=None,
                    rounded: bool = True) -> float:
    """The e1 bound the claim will give if it is certified [m] (what the solvers constrain).

    ``rounded=False`` skips the claim's upward rounding of D and the level (three significant
    digits, at most 1 %) and of E (two, at most 10 %): a smooth function of the gains for
    finite differences, which the rounded staircase is not (a relative step of 1e-5 in mu or
    omega_e moves the rounded bound by 0 or by a whole rounding step).
    """
    extra = noise.peak_factor * noise.sigma_y if noise is not None else 0.0
    if rounded:
        D, E = _up(D), _up(E, 2)
    return math.sqrt(2 * _level(G, D, E, mass, rounded)) / (G.c_e1 + G.k1) + extra


def step1_claim(controller: str, G: Record, plant: PlantParams, D: float, E: float,
                name: str = "tune-step1", model: dict | None = None,
                box: dict | None = None) -> dict:
    """The step-1 claim (as TOML tables) for gains ``G`` and input bounds ``D``, ``E``.

    ``model`` (from :func:`box_inputs`) adds the model-error inputs of a parameter box: the
    level is then computed for ``D + E/m`` plus their largest contribution. ``box`` only names
    the whole box in the description (its pressure-equation fields act through E alone).
    """
    D, E = _up(D), _up(E, 2)
    inputs = {"d1_tilde": [-D, D], "e3": [-E, E]}
    extra = 0.0
    if model:
        inputs.update({k: [float(a), float(b)] for k, (a, b) in model.items()})
        extra = model_error_d1(model, plant)
    level = _level(G, D + extra, E, plant.mass)
    fields = dict(box or {})
    fields.update({k.removeprefix("true_"): model[k] for k in (model or {})
                   if k.startswith("true_")})
    box = "" if not fields else " over a parameter box (" + ", ".join(
        f"{k} in [{a:.6g}, {b:.6g}]" for k, (a, b) in fields.items()) + ")"
    return {
        "claim": {
            "name": name,
            "description": "Step 1 with the e3/m coupling for tuned gains: ultimate bound on s1"
                           + box,
            "system": "step1",
            "controller": controller,
            "lyapunov": "0.5*s1^2",
            "condition": "decrease",
            "level": level,
            "expect": "certified",
        },
        "states": {"s1": [-1.0, 1.0]},
        "inputs": inputs,
        "gains": G.to_dict(),
        "plant": plant.to_dict(),
        "budget": {"max_seconds": 20.0},
    }


# -- parameter boxes ---------------------------------------------------------------------------
def check_box(box: dict | None, nominal: PlantParams) -> dict | None:
    """Validate ``{PlantParams field: (lo, hi)}`` (one-line InputError); return it as floats."""
    if box is None:
        return None
    if not isinstance(box, dict):
        raise InputError("box", box, "a dict {PlantParams field: (lo, hi)}")
    allowed = VELOCITY_FIELDS + PRESSURE_FIELDS
    out = {}
    for k, v in box.items():
        if k not in allowed:
            raise InputError(f"box.{k}", v, "a plant field the step-1 claim can quantify: one of "
                             f"{', '.join(allowed)} (area, friction_velocity and input_limit "
                             "change the reduction itself)")
        try:
            lo, hi = (float(x) for x in v)
        except (TypeError, ValueError):
            raise InputError(f"box.{k}", v, "a pair (lo, hi) in the field's unit") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"box.{k}", v, "finite 0 < lo <= hi in the field's unit")
        for x in (lo, hi):
            nominal.replace(**{k: x})  # the field's own range (InputError names it)
        out[k] = (lo, hi)
    return out


def box_from_spread(spread_set, nominal_plant: PlantParams) -> dict:
    """The box ``{field: (lo, hi)}`` a :class:`~ehopt.robust.spreads.SpreadSet` can reach around
    ``nominal_plant`` (its plant fields, :meth:`Spread.extremes`; rig fields are not plant
    parameters of the claim, and a zero spread gives no box entry)."""
    out = {}
    for s in spread_set.plant_spreads:
        if s.relative == 0:
            continue
        a, b = s.extremes()
        v = getattr(nominal_plant, s.parameter)
        out[s.parameter] = (v * a, v * b)
    return out


def box_plants(box: dict, nominal: PlantParams) -> list[PlantParams]:
    """Extreme plants of a box: every field at its low and high end alone, then all low and all
    high together (the plants :func:`certify` simulates for its signal and e3 maxima)."""
    plants = []
    for k, (lo, hi) in box.items():
        plants += [nominal.replace(**{k: lo}), nominal.replace(**{k: hi})]
    if len(box) > 1:
        plants += [nominal.replace(**{k: v[0] for k, v in box.items()}),
                   nominal.replace(**{k: v[1] for k, v in box.items()})]
    return plants


def signal_maxima(plant: PlantParams, res, omega_e: float) -> dict:
    """``max|v|``, ``max|v'|``, ``max|v''|`` and ``max|e3|`` of one run on the true ``plant``.

    v' is the true plant's acceleration at every recorded sample, exact from the recorded
    pressures and load; v'' its difference quotient (it misses peaks between samples, which is
    one reason the claim uses ``min(2 sup|v'|, (3/w) sup|v''|)`` times a factor).
    """
    v = np.asarray(res["v"], dtype=float)
    pl = np.asarray(res["p1"], dtype=float) - np.asarray(res["p2"], dtype=float)
    force = np.asarray(res["load"], dtype=float)
    acc = (plant.area * pl - plant.viscous_damping * v
           - plant.friction_amplitude * np.tanh(v / plant.friction_velocity) + force) / plant.mass
    jerk = np.gradient(acc, np.asarray(res.t, dtype=float)) if len(acc) > 1 else np.zeros(1)
    e3 = res["e3"] if "e3" in res.output_names else np.zeros(1)
    return {"v": float(np.max(np.abs(v))), "acc": float(np.max(np.abs(acc))),
            "jerk": float(np.max(np.abs(jerk))), "e3": float(np.max(np.abs(e3)))}


def box_inputs(box: dict, nominal: PlantParams, signals: dict, omega_e: float) -> dict:
    """Claim inputs ``{name: (lo, hi)}`` of the velocity-equation fields of ``box``.

    ``signals``: maxima over the simulated plants (:func:`signal_maxima`). ``acc_f = G v'`` is
    bounded by ``1.5 min(2 sup|v'|, (3/w) sup|v''|)``, ``vel_f = G v`` by ``1.5 min(2 sup|v|,
    (3/w) sup|v'|)`` (from simulation: 1.5 as for E), ``fric_f = G tanh(v/v_f)`` by 2 (proven:
    ``|tanh| <= 1`` and ``G = 1 - F`` with F of positive impulse response and unit L1 norm).
    """
    out = {}
    for k in VELOCITY_FIELDS:
        if k not in box:
            continue
        true, sig = MODEL_ERROR_INPUTS[k]
        if k == "mass":
            q = E3_FACTOR * min(2 * signals["acc"], 3 / omega_e * signals["jerk"])
        elif k == "viscous_damping":
            q = E3_FACTOR * min(2 * signals["v"], 3 / omega_e * signals["acc"])
        else:
            q = 2.0
        q = _up(q, 2)
        out[true] = tuple(box[k])
        out[sig] = (-q, q)
    return out


def model_error_d1(model: dict, plant: PlantParams) -> float:
    """Largest |model-error part of d1~| [m/s^2] the claim's model inputs allow (see module)."""
    total = 0.0
    for k in VELOCITY_FIELDS:
        true, sig = MODEL_ERROR_INPUTS[k]
        if true not in model:
            continue
        lo, hi = model[true]
        q = max(abs(model[sig][0]), abs(model[sig][1]))
        nom = getattr(plant, k)
        if k == "mass":
            total += max(abs(1 - lo / nom), abs(1 - hi / nom)) * q
        else:
            total += max(abs(nom - lo), abs(nom - hi)) * q / plant.mass
    # the level's radius is computed in floating point; one part in 1e12 up keeps it an over-
    # estimate of the exact sum (the verifier proves the claim either way)
    return total * (1 + 1e-12)


@dataclass
class CertifiedBound:
    """Outcome per scenario: ``bound_m`` is None unless the claim was certified.

    With a parameter box, ``box`` is it (``{field: [lo, hi]}``), ``model_inputs`` the claim's
    model-error inputs, ``signal_source`` where their bounds and E come from, and
    ``plants_simulated`` how many plants' runs entered the maxima. ``result`` is the
    :class:`~ehopt.verify.check.VerificationResult` (not serialised; :func:`write_claims`
    writes its certificate).
    """

    scenario: str
    status: str
    bound_m: float | None
    d1_tilde_bound: float
    e3_bound: float
    e3_source: str
    wall_s: float
    claim: dict
    box: dict | None = None
    model_inputs: dict = field(default_factory=dict)
    signal_source: str = ""
    plants_simulated: int = 1
    result: object = field(default=None, repr=False)

    def to_dict(self) -> dict:
        out = {"scenario": self.scenario, "status": self.status, "bound_m": self.bound_m,
               "d1_tilde_bound": self.d1_tilde_bound, "e3_bound": self.e3_bound,
               "e3_source": self.e3_source, "wall_s": self.wall_s}
        if self.box is not None:
            out.update(box={k: list(v) for k, v in self.box.items()},
                       model_inputs={k: list(v) for k, v in self.model_inputs.items()},
                       signal_source=self.signal_source,
                       plants_simulated=self.plants_simulated)
        return out


def _extreme_runs(problem, gains: Record, box: dict) -> list[list]:
    """``[(plant, result), ...]`` per scenario for the box's extreme plants (fine step)."""
    from .formulation import Evaluator

    ev = Evaluator(problem)
    rig = {} if problem.rig.is_ideal else {"rig": problem.rig}
    plants = box_plants(box, problem.plant)
    return [[(pl, ev.sim.run(pl, gains, scen, duration=problem.duration, nominal=problem.plant,
                             **rig)) for pl in plants] for scen in problem.scenarios]


def certify(problem, gains: Record, evals, noise=None, *, box=None, e3_max=None,
            extremes: bool = True, runs=None) -> list[CertifiedBound]:
    """Prove one step-1 claim per scenario with the sound verifier (``evals``: fine-grid runs).

    Parameters
    ----------
    problem : TuningProblem
        Its ``plant`` is the controller's nominal model.
    gains : Record
    evals : list of ScenarioEval
        Fine-grid runs on the nominal plant, one per scenario.
    noise : NoiseModel, optional
    box : dict, optional
        ``{PlantParams field: (lo, hi)}`` (e.g. :func:`box_from_spread`): the claim then holds
        for every true plant in the box (see the module docstring). Without it, exactly the
        one-plant claim of before.
    e3_max : list of float, optional
        Per scenario, max |e3| [N] over the caller's working set of plants (its worst plants);
        E is 1.5 x the largest of it, the nominal run's and the extreme runs'.
    extremes : bool
        With a box, also simulate its extreme plants (:func:`box_plants`) for E and the signals.
    runs : list of list of (PlantParams, SimulationResult), optional
        Per scenario, more runs (true plant, result) whose signals and e3 enter the maxima.
    """
    nominal = problem.plant
    box = check_box(box, nominal)
    if e3_max is not None and len(e3_max) != len(problem.scenarios):
        raise InputError("e3_max", e3_max, f"one value per scenario ({len(problem.scenarios)})")
    extra = [[] for _ in problem.scenarios]
    if box is not None and extremes:
        extra = [a + b for a, b in zip(extra, _extreme_runs(problem, gains, box))]
    if runs is not None:
        extra = [a + list(b) for a, b in zip(extra, runs)]
    out = []
    for i, (scen, ev) in enumerate(zip(problem.scenarios, evals)):
        start = time.perf_counter()
        D = d1_bound(gains.omega_e, scen, nominal, noise)
        e3 = ev.max_abs_e3
        source = "1.5 x max |e3| of the fine simulation (assumption)"
        model, n_plants, sig_source = {}, 1, ""
        if box is not None:
            sig = [signal_maxima(nominal, ev.result, gains.omega_e)] if ev.result is not None \
                else []
            sig += [signal_maxima(pl, r, gains.omega_e) for pl, r in extra[i]
                    if r.status == "ok"]
            if not sig:
                raise InputError("evals", scen.name, "runs with their results (ScenarioEval."
                                 "result) for the signal bounds of a box")
            failed = [(pl, r) for pl, r in extra[i] if r.status != "ok"]
            n_plants = len(sig)
            e3 = max([e3] + [s["e3"] for s in sig])
            parts = [f"the nominal run and {n_plants - 1} run(s) of plants in the box "
                     "(its extreme plants and the caller's runs)"]
            if e3_max is not None:
                parts.append("the caller's max |e3| over its working set (worst plants found)")
            source = ("1.5 x max |e3| over " + ", ".join(parts)
                      + ": from simulation, the worst plants found, not proven the worst")
            sig_max = {k: max(s[k] for s in sig) for k in ("v", "acc", "jerk")}
            model = box_inputs(box, nominal, sig_max, gains.omega_e)
            sig_source = ("acc_f, vel_f: 1.5 x min(2 sup|x|, (3/omega_e) sup|x'|) of v', v over "
                          f"the same {n_plants} run(s) (simulation); fric_f: 2 (proven)")
        if e3_max is not None:
            e3 = max(e3, float(e3_max[i]))
            if box is None:
                source = ("1.5 x max |e3| of the fine simulation and of the caller's working set "
                          "of plants (assumption)")
        E = E3_FACTOR * e3
        data = step1_claim(problem.controller, gains, nominal, D, E,
                           name=f"tune-step1-{scen.name}", model=model, box=box)
        if box is not None and failed:
            # a plant of the box whose run failed (a pressure out of range, a state not finite):
            # its e3 and signals are unbounded, so no input bound covers it and no claim is tried
            pl, r = failed[0]
            out.append(CertifiedBound(
                scenario=scen.name, status="simulation failed", bound_m=None,
                d1_tilde_bound=D, e3_bound=E, e3_source=f"{len(failed)} plant(s) of the box "
                f"failed in simulation, e.g. {changed(pl, nominal)}: {r.message}",
                wall_s=time.perf_counter() - start, claim=data, box=box, model_inputs=model,
                signal_source=sig_source, plants_simulated=n_plants))
            continue
        res = verify_claim(claim_from_dict(data, name=data["claim"]["name"]), "sound")
        b = e1_bound(res) if res.status == "certified" else None
        if b is not None and noise is not None:
            b += noise.peak_factor * noise.sigma_y
        out.append(CertifiedBound(
            scenario=scen.name, status=res.status, bound_m=b, d1_tilde_bound=D,
            e3_bound=E, e3_source=source,
            wall_s=time.perf_counter() - start, claim=data, box=box, model_inputs=model,
            signal_source=sig_source, plants_simulated=n_plants, result=res))
    return out


def changed(plant: PlantParams, nominal: PlantParams) -> str:
    """``field = value`` of the fields where ``plant`` differs from ``nominal``."""
    diff = [f"{k} = {getattr(plant, k):.6g}" for k in PlantParams.names()
            if getattr(plant, k) != getattr(nominal, k)]
    return ", ".join(diff) or "the nominal plant"


def write_claims(folder, bounds: list[CertifiedBound]) -> list[Path]:
    """Write each bound's claim (``NAME.toml``) and certificate (``NAME.cert.json``) into
    ``folder`` (created); ``ehopt verify FOLDER`` re-proves them. Returns the paths written.

    The certificate is the verifier's own (:meth:`VerificationResult.write_certificate`), for the
    claim as read back from its file (the same hash, checked). A bound not certified keeps its
    claim (``expect = "certified"``) and its undecided or refuted certificate: re-running the
    folder then says so. A bound whose claim was never checked (``simulation failed``) gets
    ``NAME.not-checked.txt`` with the reason instead of a claim.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for b in bounds:
        if b.result is None:  # never checked (a plant of the box failed): no claim to re-prove
            note = folder / f"{b.claim['claim']['name']}.not-checked.txt"
            atomic_write_text(note, f"{b.scenario}: {b.status}: {b.e3_source}\n")
            written.append(note)
            continue
        path = folder / f"{b.claim['claim']['name']}.toml"
        atomic_write_text(path, "# Written by ehopt.tune.certify.write_claims: the step-1 claim "
                          "behind a certified bound.\n" + toml_dumps(b.claim))
        written.append(path)
        claim = load_claim(path)
        if claim.hash != b.result.claim.hash:  # a TOML round trip that changed a number
            raise RuntimeError(f"{path}: the written claim differs from the one proven")
        res = dataclasses.replace(b.result, claim=claim)
        written.append(res.write_certificate(certificate_path(path)))
    return written


def worst(bounds: list[CertifiedBound]) -> float | None:
    """Largest certified bound over the scenarios, None if any is not certified."""
    vals = [b.bound_m for b in bounds]
    return None if any(v is None for v in vals) else float(np.max(vals))
