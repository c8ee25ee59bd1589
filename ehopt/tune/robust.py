"""Robust tuning over an uncertainty set, in the manner of MATLAB's ``systune`` with uncertain
parameters: tune on a working set of plants, search the box for the worst plant, add the
violators, retune, until the analysis finds none within its budget. See docs/tuning.md.

* **Working set.** The nominal plant first; every constraint of :func:`ehopt.tune.run.tune`
  (simulated max |e1|, |u|, pressures, completed runs on every scenario; loop bandwidth and the
  certified bound once) must hold on every plant of it. The objective is the worst case over
  the set (the LMI route's bounds are maxima over the frozen models of every plant).
* **Analysis** (:func:`analyse`) of the current gains: a batched Monte Carlo of ``samples``
  plants (new ones each round) through :class:`ehopt.sim.batch.BatchSimulator` (both
  scenarios); each plant's normalised violation per constraint (:func:`constraint_scores`:
  max |e1| / bound and max |u| / (u_margin u_max) per scenario, :data:`FAILED_SCORE` for both
  constraints of a scenario whose run failed) and combined (their largest); one log-linear fit
  per constraint against the standard draws (the sensitivities; the combined score's fit too,
  kept as ``sensitivity``). A single fit of the combined score follows the constraint that is
  the largest on most samples and can miss another's corner, so the analysis runs, for every
  constraint's fit and the combined one, the all-unfavourable corner and the large-slopes-only
  corner (:func:`corner_set`, deduplicated); then a pattern search from the worst few plants,
  each along the fit of the constraint that binds on it; then the corners next to the worst
  corners (one parameter flipped: small slopes are within the fit's scatter); then the worst
  plant with other noise seeds. Every plant whose combined score exceeds 1 is a violator; the
  worst ``add`` enter the working set (the others are checked again at the next round, so the
  loop still stops only when none is left).
* Plants are points ``z`` of the standard box (``value = nominal (1 + s z)``,
  :meth:`ehopt.robust.spreads.SpreadSet.apply`) with a noise seed; their params files re-run
  with ``ehopt simulate --params``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..robust.montecarlo import MonteCarloSpec, run_montecarlo, simulator_for
from ..robust.spreads import SpreadSet
from ..sim.batch import BatchSimulator

__all__ = ["Plant", "Uncertainty", "Analysis", "analyse", "analysis_seed", "validation_seed",
           "score_rows", "constraint_scores", "constraint_names", "corner_set", "FAILED_SCORE",
           "candidates_max"]

FAILED_SCORE = 1e3
"""Normalised violation of a run that did not complete (pressure out of range, not finite)."""
STEP = 0.5
"""Pattern-search step in the standard box (a quarter of its width)."""


@dataclass(frozen=True)
class Uncertainty:
    """The uncertainty of a robust request and the search's budget.

    Attributes
    ----------
    spreads : SpreadSet
        Spreads of the true plant around the nominal one (``--spread``, ``--spread-file``).
    samples : int
        Plants of each round's batched Monte Carlo (``--samples``).
    seed : int
        Seed of the tuning samples (``--seed``); validation uses :func:`validation_seed`.
    rounds : int
        Outer iterations (tune on the set, analyse) at most.
    add : int
        Violators added to the working set per round, worst first.
    refine : int
        Worst plants refined by the pattern search per round.
    validate : int
        Fresh plants of the validation (``--validate``).
    workers : int, optional
        Local worker processes of the Monte Carlo runs (default: one per core).
    """

    spreads: SpreadSet
    samples: int = 128
    seed: int = 0
    rounds: int = 6
    add: int = 3
    refine: int = 3
    validate: int = 1000
    workers: int | None = None

    def __post_init__(self):
        from ..errors import InputError

        for name, lo in (("samples", 8), ("seed", 0), ("rounds", 1), ("add", 1), ("refine", 0),
                         ("validate", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"--{name}", v, f"a whole number >= {lo}")
        if not self.spreads.spreads:
            raise InputError("--spread", "no spread", "at least one spread parameter")

    def to_dict(self) -> dict:
        return {"spreads": self.spreads.to_list(), "samples": self.samples, "seed": self.seed,
                "rounds": self.rounds, "add": self.add, "refine": self.refine,
                "validate": self.validate, "validation_seed": validation_seed(self.seed)}


def analysis_seed(seed: int, round_: int) -> int:
    """Seed of round ``round_``'s Monte Carlo (a fresh set of plants each round)."""
    return int(np.random.SeedSequence([int(seed), 1, int(round_)]).generate_state(1)[0])


def validation_seed(seed: int, rounds: int = 64) -> int:
    """Seed of the validation: derived apart from every tuning round's, and checked to differ."""
    used = {analysis_seed(seed, r) for r in range(rounds)} | {int(seed)}
    k = 2
    while True:
        v = int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0])
        if v not in used:
            return v
        k += 1


@dataclass(frozen=True)
class Plant:
    """A plant of the uncertainty set: standard draws ``z`` and the rig's noise seed."""

    z: tuple
    noise_seed: int
    source: str = "sample"

    def params(self, spreads: SpreadSet, nominal, rig):
        """``(true plant, rig)`` of this point."""
        plant = spreads.apply(nominal, self.z)
        if rig.is_ideal and not spreads.rig_spreads:
            return plant, rig
        return plant, spreads.apply_rig(rig, self.z, self.noise_seed)

    def values(self, spreads: SpreadSet, nominal, rig) -> dict:
        """The spread parameters' values (plant and rig fields) of this point."""
        plant, r = self.params(spreads, nominal, rig)
        return {s.parameter: float(getattr(r if s.on_rig else plant, s.parameter))
                for s in spreads.spreads}


def constraint_names(problem) -> list[str]:
    """Names of the analysis' constraints, in the column order of :func:`constraint_scores`."""
    return [f"{kind} ({scen.name})" for scen in problem.scenarios
            for kind in ("max |e1|", "max |u|")]


def constraint_scores(problem, rows: list[list[dict]]) -> np.ndarray:
    """Normalised violation per plant (row) and constraint (column, :func:`constraint_names`):
    max |e1| / bound and max |u| / (u_margin u_max) of each scenario; a run that did not complete
    counts :data:`FAILED_SCORE` for both constraints of its scenario."""
    ulim = problem.u_margin * problem.plant.input_limit
    order = {scen.name: k for k, scen in enumerate(problem.scenarios)}
    out = np.zeros((len(rows), 2 * len(order)))
    for i, per in enumerate(rows):
        for k, r in enumerate(per):
            c = 2 * order.get(r.get("scenario"), k)
            if r["status"] != "ok":
                out[i, c:c + 2] = FAILED_SCORE
            else:
                out[i, c:c + 2] = r["max_abs_error_m"] / problem.bound, r["max_abs_u"] / ulim
    return out


def score_rows(problem, rows: list[list[dict]]) -> np.ndarray:
    """Normalised violation per plant: the largest over scenarios of max |e1| / bound and
    max |u| / (u_margin u_max); :data:`FAILED_SCORE` for a run that did not complete."""
    if not rows:
        return np.zeros(0)
    return constraint_scores(problem, rows).max(axis=1)


@dataclass
class Analysis:
    """One analysis of a gain set: every plant looked at, its scores and rows, the violators.

    ``scores`` is the combined normalised violation (the largest over ``constraints``),
    ``by_constraint`` its columns; ``sensitivity`` the fit of the combined score,
    ``sensitivity_by_constraint`` one fit per constraint (name -> slopes per spread parameter).
    """

    plants: list
    scores: np.ndarray
    rows: list
    sensitivity: list
    wall_s: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)
    by_constraint: np.ndarray | None = None
    sensitivity_by_constraint: dict = field(default_factory=dict)

    def order(self) -> list[int]:
        return [int(i) for i in np.argsort(-self.scores, kind="stable")]

    def violators(self) -> list[int]:
        return [i for i in self.order() if self.scores[i] > 1.0]

    @property
    def worst(self) -> int:
        return self.order()[0]

    def binding(self, i: int) -> str:
        """The constraint with the largest normalised violation on plant ``i``."""
        if self.by_constraint is None or not self.constraints:
            return ""
        return self.constraints[int(np.argmax(self.by_constraint[i]))]


class PlantRunner:
    """Runs arbitrary plants of the set through the batched kernel (and seeded samples through
    :func:`ehopt.robust.montecarlo.run_montecarlo`, on the worker processes)."""

    def __init__(self, problem, unc: Uncertainty):
        self.problem, self.unc = problem, unc
        self.layout = None
        from ..controllers import get_controller

        ctrl = get_controller(problem.controller)
        if hasattr(ctrl, "layout"):
            self.layout = ctrl.layout.to_dict()

    def spec(self, gains, scenario, n: int, seed: int, batch: int = 64) -> MonteCarloSpec:
        pb = self.problem
        return MonteCarloSpec(controller=pb.controller, gains=gains, scenario=scenario,
                              nominal=pb.model, spreads=self.unc.spreads, n=n, seed=seed,
                              layout=self.layout, dt=pb.dt, duration=pb.duration, batch=batch,
                              rig=pb.rig)

    def montecarlo(self, gains, n: int, seed: int, progress: bool = False):
        """Per scenario, the :class:`MonteCarloResult` of ``n`` plants of ``seed``."""
        return [run_montecarlo(self.spec(gains, s, n, seed), workers=self.unc.workers,
                               progress=progress) for s in self.problem.scenarios]

    def run(self, gains, plants: list[Plant]) -> list[list[dict]]:
        """Rows (figures, status) per plant and scenario for arbitrary points of the box."""
        pb = self.problem
        params = [p.params(self.unc.spreads, pb.model, pb.rig) for p in plants]
        out = [[] for _ in plants]
        for scen in pb.scenarios:
            spec = self.spec(gains, scen, len(plants), 0, batch=min(64, max(8, len(plants))))
            sim = simulator_for(spec)
            if isinstance(sim, BatchSimulator):
                res = sim.run([a for a, _ in params], gains, scen, nominal=pb.model,
                              duration=pb.duration, rigs=[b for _, b in params])
                rows = [res.row(i) for i in range(len(plants))]
            else:  # no batched kernel here: one run each (same numbers, slower)
                rows = []
                for a, b in params:
                    r = sim.run(a, gains, scen, nominal=pb.model, duration=pb.duration, rig=b)
                    rows.append({**r.metrics, "status": r.status, "message": r.message})
            for k, row in enumerate(rows):
                out[k].append({**row, "scenario": scen.name})
        return out


def _montecarlo_rows(results) -> list[list[dict]]:
    n = len(results[0].status)
    return [[{"max_abs_error_m": float(r.metrics["max_abs_error_m"][i]),
              "max_abs_u": float(r.metrics["max_abs_u"][i]),
              "rms_du_dt": float(r.metrics["rms_du_dt"][i]),
              "status": r.status[i], "message": r.message[i],
              "scenario": r.spec.scenario.name} for r in results] for i in range(n)]


def _sensitivity(Z: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Slopes of log(normalised violation) against the standard draws (least squares); one
    column of slopes per column of ``scores`` when it is a matrix."""
    y = np.log(np.clip(scores, 1e-6, FAILED_SCORE))
    X = np.hstack([np.ones((len(Z), 1)), Z])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    return coef[1:]


def _corners(b: np.ndarray, uniform: np.ndarray) -> list[np.ndarray]:
    """Box corners the sensitivity points to: every uniform parameter at the end its slope's sign
    says (the all-unfavourable corner; normal ones nominal), and only the parameters with at least
    a quarter of the largest slope of the uniform ones (the others nominal)."""
    full = np.where(uniform, np.sign(b), 0.0)
    if not np.any(full):
        return []
    # a quarter of the largest slope of a parameter that goes to a corner (a normal one does not)
    big = np.where(np.abs(b) >= 0.25 * np.abs(np.where(uniform, b, 0.0)).max(), full, 0.0)
    out = [full]
    if not np.array_equal(big, full):
        out.append(big)
    return out


def corner_set(slopes: list[np.ndarray], uniform: np.ndarray) -> list[np.ndarray]:
    """The corners of every fit in ``slopes`` (:func:`_corners`), in order, without repeats and
    without the nominal point (a fit with no uniform slope points nowhere)."""
    out, seen = [], set()
    for b in slopes:
        for c in _corners(np.asarray(b, float), uniform):
            key = tuple(float(v) for v in c)
            if key not in seen and np.any(c):
                seen.add(key)
                out.append(np.array(key))
    return out


def _moves(z: np.ndarray, b: np.ndarray, lim: np.ndarray, top: int = 3) -> list[np.ndarray]:
    """Pattern-search moves from ``z``: a step along the sensitivity's sign, and a step in each of
    the ``top`` most sensitive parameters alone (kept in the box)."""
    s = np.sign(b)
    out = [np.clip(z + STEP * s, -lim, lim)]
    for j in np.argsort(-np.abs(b))[:top]:
        if s[j] == 0:
            continue
        zj = z.copy()
        zj[j] = np.clip(zj[j] + STEP * s[j], -lim[j], lim[j])
        out.append(zj)
    return out


def _flips(z: np.ndarray, uniform: np.ndarray) -> list[np.ndarray]:
    """The corners next to corner ``z``: one uniform parameter at its other end."""
    out = []
    for j in np.flatnonzero(uniform & (z != 0)):
        zj = z.copy()
        zj[j] = -zj[j]
        out.append(zj)
    return out


def candidates_max(unc: Uncertainty, n_scenarios: int, passes: int = 2) -> int:
    """Most plants one :func:`analyse` call runs (each on every scenario): the samples, two
    corners per fit (one fit per constraint and the combined one), ``passes`` pattern-search
    passes of ``refine`` plants with four moves each, ``passes`` passes of corner flips (one per
    uniform parameter) from ``refine`` corners, and ``refine`` noise seeds at the worst plant.
    The cost estimate of ``ehopt tune`` counts this many."""
    n_uniform = sum(s.distribution == "uniform" for s in unc.spreads.spreads)
    corners = 2 * (2 * n_scenarios + 1)
    return (unc.samples + corners + passes * unc.refine * 4 + passes * unc.refine * n_uniform
            + unc.refine)


def analyse(problem, unc: Uncertainty, gains, round_: int, runner: PlantRunner,
            progress=None, passes: int = 2) -> Analysis:
    """Look for the worst plants of the box for ``gains`` (see the module docstring)."""
    spreads = unc.spreads
    seed = analysis_seed(unc.seed, round_)
    t0 = time.perf_counter()
    mc = runner.montecarlo(gains, unc.samples, seed, progress=progress is not None)
    rows = _montecarlo_rows(mc)
    plants = []
    for i in range(unc.samples):
        noise_seed = int(np.random.SeedSequence([seed, i, 1]).generate_state(1)[0])
        plants.append(Plant(tuple(spreads.draws(seed, i)), noise_seed, "sample"))
    names = constraint_names(problem)
    S = constraint_scores(problem, rows)
    scores = S.max(axis=1)
    t_mc = time.perf_counter() - t0
    Z = np.array([p.z for p in plants])
    b = _sensitivity(Z, scores)
    B = _sensitivity(Z, S)  # one column of slopes per constraint
    uniform = np.array([s.distribution == "uniform" for s in spreads.spreads])
    lim = np.where(uniform, 1.0, 3.0)
    # each constraint's corners with the noise seed of the sample worst in that constraint; the
    # combined fit's last (it is what the analysis tried before it fitted per constraint)
    seen = {p.z for p in plants}
    corners = []
    for c, slope in [*((c, B[:, c]) for c in range(len(names))), (None, b)]:
        w = plants[int(np.argmax(S[:, c] if c is not None else scores))]
        for z in corner_set([slope], uniform):
            q = Plant(tuple(float(v) for v in z), w.noise_seed, "corner")
            if q.z not in seen:
                seen.add(q.z)
                corners.append(q)
    t1 = time.perf_counter()
    n0 = len(plants)

    def _extend(cand, r):
        nonlocal S, scores
        sc = constraint_scores(problem, r)
        plants.extend(cand)
        rows.extend(r)
        S = np.vstack([S, sc])
        scores = np.concatenate([scores, sc.max(axis=1)])
        parent.update(zip((c.z for c in cand), sc.max(axis=1)))
        worst_c.update(zip((c.z for c in cand), np.argmax(sc, axis=1)))
        return sc

    def fresh(frontier, step, source):
        """The points ``step(p)`` gives from each plant of ``frontier`` not looked at yet."""
        out = []
        for p in frontier:
            for z in step(p):
                q = Plant(tuple(z), p.noise_seed, source)
                if q.z not in seen:
                    seen.add(q.z)
                    out.append(q)
        return out

    # the corners are always run (also with refine = 0); the search from the worst few
    frontier = [plants[i] for i in np.argsort(-scores, kind="stable")[:unc.refine]]
    parent = dict(zip((p.z for p in plants), scores))
    worst_c = dict(zip((p.z for p in plants), np.argmax(S, axis=1)))
    for k in range(passes):
        # along the fit of the constraint that binds on each plant
        cand = (list(corners) if k == 0 else []) + fresh(
            frontier, lambda p: _moves(np.array(p.z), B[:, worst_c[p.z]], lim), "refined")
        if not cand:
            break
        base = max((parent[p.z] for p in frontier), default=0.0)
        sc = _extend(cand, runner.run(gains, cand))
        s = sc.max(axis=1)
        # the next pass continues from the moves that made things worse than their start
        frontier = [c for c, v in zip(cand, s) if c.source == "refined" and v > base][
            :unc.refine]
        if not frontier:
            break
    # then from the worst corners, one uniform parameter flipped to its other end at a time: the
    # signs of the small slopes are within the fit's scatter (the |u| peaks on the rig are set by
    # the noise as much as by them), and the pattern search's half steps cannot flip a corner
    frontier = [plants[i] for i in np.argsort(-scores, kind="stable")
                if plants[i].source == "corner"][:unc.refine]
    base = 0.0
    for _ in range(passes if frontier else 0):
        cand = fresh(frontier, lambda p: _flips(np.array(p.z), uniform), "corner")
        if not cand:
            break
        base = max(base, max(parent[p.z] for p in frontier))
        sc = _extend(cand, runner.run(gains, cand))
        up = [j for j in np.argsort(-sc.max(axis=1), kind="stable") if sc[j].max() > base]
        frontier = [cand[j] for j in up[:unc.refine]]
        if not frontier:
            break
    # and the worst plant with the noise seeds of the worst samples (the peaks of |u| and of the
    # error depend on the noise realisation too)
    w = plants[int(np.argmax(scores))]
    cand = [Plant(w.z, plants[i].noise_seed, "noise") for i in np.argsort(-scores[:n0],
                                                                             kind="stable")
            if plants[i].noise_seed != w.noise_seed][:unc.refine]
    if cand:
        _extend(cand, runner.run(gains, cand))
    params = spreads.parameters
    return Analysis(plants, scores, rows, b.tolist(),
                    {"montecarlo_s": t_mc, "refine_s": time.perf_counter() - t1},
                    constraints=names, by_constraint=S,
                    sensitivity_by_constraint={n: dict(zip(params, B[:, c].tolist()))
                                               for c, n in enumerate(names)})
