"""The tuning problem: decision variables, objectives, constraints, and their fine-grid evaluation.

See ``docs/tuning.md`` for the derivation and the reasons behind each constraint. Both solvers
(:mod:`ehopt.tune.nlp`, :mod:`ehopt.tune.lmi`) take a :class:`TuningProblem` and return gains;
:func:`evaluate` is the judge of both: it simulates every scenario at the controller's fine step and
measures exactly what the constraints and objectives name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..closedloop import build_closed_loop
from ..errors import InputError
from ..params import PlantParams
from ..records import Record
from ..rig.params import RigParams
from ..scenarios import Scenario, load_scenario
from ..sim.single import Simulator

__all__ = [
    "OBJECTIVES",
    "METHODS",
    "Decision",
    "NoiseModel",
    "TuningProblem",
    "ScenarioEval",
    "parse_vary",
    "noise_model",
    "designed_rates",
    "loop_bandwidth",
    "evaluate",
]

OBJECTIVES = ("activity", "omega", "error")
METHODS = ("nlp", "lmi")
DEFAULT_VARY = ("k1", "c_e1", "mu", "eta1", "mu2", "K2", "omega_e")


@dataclass(frozen=True)
class Decision:
    """One tuned gain with its bounds (in the gain's own unit)."""

    name: str
    lo: float
    hi: float


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise the linear (LMI) model and the certified bound assume.

    ``sigma_*`` are RMS values; the peak-to-peak bounds treat the noise as bounded by
    ``peak_factor`` sigma (band-limited Gaussian noise exceeds 3 sigma 0.3 % of the time).
    """

    sigma_y: float = 1e-6
    """Position noise RMS [m] (issue 8: about 1 um)."""
    sigma_p: float = 0.05e6
    """Pressure noise RMS per chamber [Pa] (issue 8: about 0.05 MPa)."""
    bandwidth: float = 2 * math.pi * 1000.0
    """Noise bandwidth [rad/s] (white up to the Nyquist frequency of a 2 kHz controller)."""
    peak_factor: float = 3.0
    """Peak bound as a multiple of the RMS [-]."""

    @property
    def sigmas(self) -> np.ndarray:
        return np.array([self.sigma_y, self.sigma_p, self.sigma_p])


@dataclass(frozen=True)
class TuningProblem:
    """Everything a solver needs; validated by :meth:`create`.

    Attributes
    ----------
    controller : str
        Registered controller name (a backstepping law: the certified bound needs a step-1 claim).
    scenarios : tuple of Scenario
        Scenarios every constraint must hold on.
    bound : float
        E_max [m]: simulated max |e1| and the certified ultimate |e1| bound must not exceed it.
    objective : str
        ``activity`` (RMS du/dt [V/s]), ``omega`` (omega_e [rad/s]) or ``error`` (max |e1| [m]).
    vary : tuple of Decision
        The tuned gains; the others keep their start values.
    start : Record
        Start (and fixed) gains.
    plant : PlantParams
        True and nominal plant.
    u_margin : float
        |u| <= u_margin u_max on every scenario [-].
    valve_bandwidth : float or None
        Servo-valve bandwidth [rad/s]; the loop crossover must stay below
        ``bandwidth_fraction`` times it. None: an ideal valve, no bandwidth constraint.
    bandwidth_fraction : float
        See ``valve_bandwidth`` [-].
    omega_max : float
        Largest admissible ESO bandwidth [rad/s].
    noise : NoiseModel
        Noise the LMI route and the certified bound assume.
    dt : float
        Fine simulation step [s] (the controller's recommended step by default).
    duration : float or None
        Simulated time [s] (the scenarios' own by default; tests use short horizons).
    rig : RigParams
        Rig effects of the simulated plant (valve, noise, sampling, ESO velocity; ideal by
        default). :meth:`create` derives ``noise``, ``valve_bandwidth`` and ``omega_max`` from it.
    """

    controller: str
    scenarios: tuple[Scenario, ...]
    bound: float
    objective: str
    vary: tuple[Decision, ...]
    start: Record
    plant: PlantParams = field(default_factory=PlantParams)
    u_margin: float = 0.8
    valve_bandwidth: float | None = None
    bandwidth_fraction: float = 0.5
    omega_max: float = 5000.0
    noise: NoiseModel = field(default_factory=NoiseModel)
    dt: float = 1e-4
    duration: float | None = None
    rig: RigParams = field(default_factory=RigParams)
    certified_max: float | None = None
    """Limit of the certified |e1| bound [m] (None: ``bound``). A robust request may ask the
    simulated error for less than the certificate can prove (``--certified-bound``)."""
    require_certificate: bool = True
    """Whether the certified bound is a constraint (``--no-certificate``: not required, e.g. for
    ``rbfsmeso-adaptive``, whose sigma-modified, projected adaptive law the verifier's step-1
    reduction does not cover; the simulated constraints still hold)."""
    nominal: PlantParams | None = None
    """The controller's model when it differs from the simulated ``plant`` (a plant of the
    uncertainty set, :meth:`at`); None: the controller knows the plant."""

    @property
    def model(self) -> PlantParams:
        """The plant the controller is designed on (``nominal``, else ``plant``)."""
        return self.plant if self.nominal is None else self.nominal

    def at(self, plant: PlantParams, rig: RigParams | None = None) -> TuningProblem:
        """The same request on another true plant (and rig), the controller keeping this
        problem's model. The noise model follows the rig; the loop-bandwidth limit stays this
        problem's (a robust request sets it for the slowest valve of its set)."""
        rig = self.rig if rig is None else rig
        changes = {"plant": plant, "rig": rig, "nominal": self.model}
        if rig.has_noise:
            changes["noise"] = noise_model(rig, self.dt)
        return replace(self, **changes)

    @property
    def noisy_plant(self) -> bool:
        """Whether the simulated plant has sensor noise (certified and peak bounds include it)."""
        return self.rig.has_noise

    @classmethod
    def create(
        cls,
        controller: str,
        scenarios=("low-speed", "high-speed"),
        bound: float = 1e-5,
        objective: str = "activity",
        vary: str | None = None,
        start: Record | None = None,
        **kwargs,
    ) -> TuningProblem:
        """Validate the request (one-line InputError) before anything is computed."""
        from ..controllers import get_controller

        ctrl = get_controller(controller)
        if not hasattr(ctrl, "layout"):
            raise InputError(
                "--controller", controller,
                "a backstepping law with a step-1 claim (rbfsmeso-corrected or rbfsmeso)",
            )
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not (
            math.isfinite(bound) and 0 < bound < 0.1
        ):
            raise InputError("--bound", bound, "a tracking-error bound in (0, 0.1) m")
        cm = kwargs.get("certified_max")
        if cm is not None and (isinstance(cm, bool) or not isinstance(cm, (int, float))
                               or not (math.isfinite(cm) and bound <= cm < 0.1)):
            raise InputError("--certified-bound", cm,
                             f"a certified-bound limit in [--bound = {bound:g}, 0.1) m")
        if objective not in OBJECTIVES:
            raise InputError("--objective", objective, f"one of {', '.join(OBJECTIVES)}")
        if not scenarios:
            raise InputError("--scenario", scenarios, "at least one scenario")
        scen = tuple(s if isinstance(s, Scenario) else load_scenario(s) for s in scenarios)
        start = ctrl.default_gains() if start is None else start
        if kwargs.get("require_certificate", True) and "sigma_f2" in start.names():
            raise InputError("--controller", controller,
                             "a law the step-1 claim covers (the verifier does not reduce "
                             "sigma-modified, projected adaptive laws), or --no-certificate")
        decisions = parse_vary(vary, start)
        rig0 = kwargs.get("rig") or RigParams()
        omega_max = kwargs.get("omega_max", cls.omega_max)
        if rig0.sample_rate > 0:
            omega_max = min(omega_max, 1.5 * rig0.sample_rate)
        decisions = tuple(
            Decision(d.name, d.lo, min(d.hi, omega_max)) if d.name == "omega_e" else d
            for d in decisions
        )
        if start.omega_e > omega_max:
            raise InputError("gains.omega_e", start.omega_e,
                             f"a start value <= {omega_max:g} rad/s")
        if objective == "omega" and "omega_e" not in [d.name for d in decisions]:
            raise InputError("--vary", vary, "a list including omega_e for --objective omega")
        dt = kwargs.pop("dt", None) or ctrl.recommended_dt
        rig = kwargs.get("rig") or RigParams()
        if rig.has_noise:
            kwargs["noise"] = noise_model(rig, dt)
        if rig.valve_order > 0 and kwargs.get("valve_bandwidth") is None:
            kwargs["valve_bandwidth"] = 2 * math.pi * rig.valve_bandwidth
        if rig.sample_rate > 0:  # Euler-discretised ESO: stable for omega_e Ts < 2; keep 25 % off
            kwargs["omega_max"] = min(kwargs.get("omega_max", cls.omega_max),
                                      1.5 * rig.sample_rate)
        return cls(controller=controller, scenarios=scen, bound=float(bound), objective=objective,
                   vary=decisions, start=start, dt=dt, **kwargs)

    @property
    def certified_limit(self) -> float:
        """Limit of the certified |e1| bound [m]."""
        return self.bound if self.certified_max is None else self.certified_max

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.vary)

    @property
    def loop_bandwidth_max(self) -> float | None:
        """Largest admissible loop crossover [rad/s] (None: no constraint)."""
        if self.valve_bandwidth is None:
            return None
        return self.bandwidth_fraction * self.valve_bandwidth

    def gains(self, values) -> Record:
        """Start gains with the varied ones replaced by ``values`` (in ``vary`` order)."""
        return self.start.replace(**{n: float(v) for n, v in zip(self.names, values)})

    def values(self, gains: Record) -> np.ndarray:
        return np.array([getattr(gains, n) for n in self.names], dtype=float)

    def clip(self, values) -> np.ndarray:
        lo = np.array([d.lo for d in self.vary])
        hi = np.array([d.hi for d in self.vary])
        return np.clip(np.asarray(values, dtype=float), lo, hi)


def noise_model(rig: RigParams, dt: float) -> NoiseModel:
    """The noise model of a noisy rig (its levels and band; white up to fs/2 by default)."""
    fs = rig.sample_rate or 1.0 / dt
    band = rig.noise_bandwidth or fs / 2
    return NoiseModel(sigma_y=rig.noise_position, sigma_p=rig.noise_pressure,
                      bandwidth=2 * math.pi * band)


def designed_rates(G) -> dict:
    """The rates [1/s] the backstepping design gives its error loops (linearised switching terms).

    ``e1`` filter ``c_e1 + k1``; s1 loop ``mu + (2/pi) eta1 K1``; s2 loop (the force loop, the one
    the valve must follow) ``mu2 + (2/pi) eta2 K2`` (``mu2`` only on the corrected law). Works on
    numbers and on CasADi symbols.
    """
    mu2 = G["mu2"] if "mu2" in G else 0.0
    return {"e1": G["c_e1"] + G["k1"], "s1": G["mu"] + 2 / math.pi * G["eta1"] * G["K1"],
            "s2": mu2 + 2 / math.pi * G["eta2"] * G["K2"]}


def loop_bandwidth(gains: Record) -> float:
    """Fastest designed loop rate [rad/s] (see :func:`designed_rates`)."""
    return float(max(designed_rates(gains.to_dict()).values()))


def parse_vary(text: str | None, start: Record) -> tuple[Decision, ...]:
    """``"k1,c_e1=2:40,omega_e"``: gains to tune, optional ``lo:hi`` bounds.

    Without bounds a gain ranges over [start/100, 100 start].
    """
    if text is None:
        items = [n for n in DEFAULT_VARY if n in start.names()]
    else:
        items = [s.strip() for s in str(text).split(",") if s.strip()]
        if not items:
            raise InputError("--vary", text, "a comma-separated list of gain names")
    out, seen = [], set()
    for item in items:
        name, _, rng = item.partition("=")
        name = name.strip()
        if name not in start.names():
            raise InputError("--vary", name, f"gain names among {', '.join(start.names())}")
        if name in seen:
            raise InputError("--vary", name, "each gain once")
        seen.add(name)
        x0 = float(getattr(start, name))
        if rng:
            try:
                lo, hi = (float(v) for v in rng.split(":"))
            except ValueError:
                raise InputError(f"--vary {name}", rng, "bounds lo:hi (numbers)") from None
        else:
            lo, hi = x0 / 100, x0 * 100
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= x0 <= hi):
            raise InputError(
                f"--vary {name}", rng or f"{lo}:{hi}",
                f"bounds 0 < lo <= start ({x0:g}) <= hi (tuning works on log-gains)",
            )
        out.append(Decision(name, lo, hi))
    return tuple(out)


@dataclass
class ScenarioEval:
    """Fine-grid figures of one gain set on one scenario."""

    scenario: str
    status: str
    message: str
    max_abs_error_m: float
    activity: float
    max_abs_u: float
    pressure_min: float
    pressure_max: float
    max_abs_e3: float
    result: object = None

    def summary(self) -> dict:
        return {"max_abs_error_m": self.max_abs_error_m, "activity": self.activity,
                "max_abs_u": self.max_abs_u, "status": self.status}


class Evaluator:
    """Compiled fine-step simulator of the problem's controller (one compile per structure)."""

    def __init__(self, problem: TuningProblem):
        self.problem = problem
        rig = None if problem.rig.is_ideal else problem.rig
        self.sim = Simulator(build_closed_loop(problem.controller) if rig is None
                             else problem.controller, dt=problem.dt, rig=rig)
        self.loop = self.sim.loop
        self.runs = 0

    def pack(self, gains: Record, scenario: Scenario) -> np.ndarray:
        """The simulator's parameter vector for ``gains`` on ``scenario``."""
        pb = self.problem
        if pb.rig.is_ideal:
            return self.loop.pack(pb.plant, gains, scenario, pb.nominal)
        return self.loop.pack(pb.plant, gains, scenario, pb.rig, pb.nominal)

    def __call__(self, gains: Record, problem: TuningProblem | None = None) -> list[ScenarioEval]:
        """Every scenario of ``problem`` (default: the evaluator's; another plant of the same
        structure, :meth:`TuningProblem.at`, reuses the compiled simulator)."""
        pb = self.problem if problem is None else problem
        return [self.scenario(gains, s, pb) for s in pb.scenarios]

    def scenario(self, gains: Record, scenario: Scenario,
                 problem: TuningProblem | None = None) -> ScenarioEval:
        self.runs += 1
        pb = self.problem if problem is None else problem
        res = self.sim.run(pb.plant, gains, scenario, duration=pb.duration, nominal=pb.nominal,
                           **({} if pb.rig.is_ideal else {"rig": pb.rig}))
        p1, p2 = res["p1"], res["p2"]
        e3 = res["e3"] if "e3" in res.output_names else np.zeros(1)
        return ScenarioEval(
            scenario=scenario.name, status=res.status, message=res.message,
            max_abs_error_m=res.metrics["max_abs_error_m"], activity=res.metrics["rms_du_dt"],
            max_abs_u=res.metrics["max_abs_u"],
            pressure_min=float(min(p1.min(), p2.min())),
            pressure_max=float(max(p1.max(), p2.max())),
            max_abs_e3=float(np.max(np.abs(e3))), result=res,
        )


def evaluate(problem: TuningProblem, gains: Record, evaluator: Evaluator | None = None):
    """Fine-grid evaluation of ``gains`` on every scenario (list of :class:`ScenarioEval`)."""
    return (evaluator or Evaluator(problem))(gains)


def violations(problem: TuningProblem, evals: list[ScenarioEval], extra: dict | None = None):
    """Constraints violated by fine-grid figures: list of ``(name, value, limit, unit)``.

    ``extra`` adds model constraints computed elsewhere: ``loop_bandwidth`` [rad/s] and
    ``certified_bound`` [m] (None when no certificate could be obtained).
    """
    P = problem.plant
    out = []
    for ev in evals:
        s = ev.scenario
        if ev.status != "ok":
            out.append((f"simulation ({s})", ev.message, "completes", ""))
            continue
        if ev.max_abs_error_m > problem.bound:
            out.append((f"simulated max |e1| ({s})", ev.max_abs_error_m, problem.bound, "m"))
        if ev.max_abs_u > problem.u_margin * P.input_limit:
            out.append((f"max |u| ({s})", ev.max_abs_u, problem.u_margin * P.input_limit, "V"))
        if ev.pressure_min < P.return_pressure or ev.pressure_max > P.supply_pressure:
            out.append((f"pressures ({s})", [ev.pressure_min, ev.pressure_max],
                        [P.return_pressure, P.supply_pressure], "Pa"))
    extra = extra or {}
    wl = problem.loop_bandwidth_max
    if wl is not None and extra.get("loop_bandwidth", 0.0) > wl:
        out.append(("loop bandwidth", extra["loop_bandwidth"], wl, "rad/s"))
    if "certified_bound" in extra and problem.require_certificate:
        cb = extra["certified_bound"]
        if cb is None or cb > problem.certified_limit:
            out.append(("certified |e1| bound", cb, problem.certified_limit, "m"))
    return out
