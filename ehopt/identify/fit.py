"""Fitting logs: :func:`identify` and its result, :class:`IdentifyResult`.

::

    from ehopt.identify import identify, load_log
    from ehopt.rig import load_params

    start = load_params("rig")
    logs = [load_log("run/pid-high-speed.csv", start.plant, start.rig.valve_bandwidth)]
    res = identify(logs, start)                   # the seven spread parameters + the valve's
    res.estimates["bulk_modulus"]                 # {"value": ..., "std": ..., "unit": "Pa", ...}
    res.plant, res.rig                            # PlantParams / RigParams with the estimates
    res.spread_set()                              # SpreadSet: 3-sigma relative spreads
    res.predict(load_log("other.csv", ...))       # the model on a log it was not fitted to
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..params import PlantParams
from ..rig.files import ParamSet
from ..rig.params import RigParams
from .covariance import Covariance, covariance
from .logs import Log
from .model import CHANNELS, RIG_FIELDS, ModelSpec, default_fields, field_unit, resolve_fields
from .predict import Prediction, fill_states, predict, steps_for
from .problem import Problem

__all__ = ["identify", "IdentifyResult", "noise_prior", "MAX_FACTOR",
           "SPREAD_CAP"]

MAX_FACTOR = 100.0
"""Besides its valid range, each fitted field stays within this factor of its start value."""
SPREAD_CAP = 0.95
"""Largest relative spread written to spread.toml (a spread must stay below 1)."""


def noise_prior(log: Log) -> dict[str, float]:
    """Noise level of each channel before the fit: the robust spread (MAD) of the third
    differences over sqrt(20), which removes a smooth signal and keeps white noise."""
    out = {}
    for name, x in log.channels.items():
        d = np.diff(x, 3)
        mad = 1.4826 * float(np.median(np.abs(d - np.median(d))))
        out[name] = mad / math.sqrt(20.0)
    return out


def _bounds(fields, plant: PlantParams, rig: RigParams) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for name in fields:
        record = rig if name in RIG_FIELDS else plant
        meta = next(f.metadata for f in type(record).quantity_fields() if f.name == name)
        start = float(getattr(record, name))
        if start <= 0:
            raise InputError(f"--params: {name}", start, "a start value > 0 to fit it (the "
                             "estimator works with log parameters)")
        a, b = start / MAX_FACTOR, start * MAX_FACTOR
        if meta["lo"] is not None:
            a = max(a, meta["lo"] * (1 + 1e-9) if meta["lo"] > 0 else a)
        if meta["hi"] is not None:
            b = min(b, meta["hi"] * (1 - 1e-12))
        if name == "supply_pressure":
            a = max(a, plant.return_pressure * 1.001)
        lo.append(math.log(a / start))
        hi.append(math.log(b / start))
    return np.array(lo), np.array(hi)


@dataclass
class IdentifyResult:
    """Estimates, covariance and records of a fit (see the module docstring)."""

    fields: tuple[str, ...]
    start: ParamSet
    theta: np.ndarray
    covariance: Covariance
    noise: dict
    residual_rms: list
    status: str
    success: bool
    iterations: int
    solve_s: float
    wall_s: float
    compile_s: float
    backend: str
    logs: list
    trajectories: list
    initial_states: list
    problem: Problem = field(repr=False)
    w: np.ndarray = field(default=None, repr=False)
    objective: float = float("nan")
    notes: list = field(default_factory=list)

    # -- estimates ------------------------------------------------------------------------------
    def _start_value(self, name: str) -> float:
        record = self.start.rig if name in RIG_FIELDS else self.start.plant
        return float(getattr(record, name))

    @property
    def values(self) -> dict[str, float]:
        return {n: self._start_value(n) * math.exp(t) for n, t in zip(self.fields, self.theta)}

    @property
    def std(self) -> dict[str, float]:
        d = np.sqrt(np.clip(np.diag(self.covariance.theta), 0.0, None))
        return {n: v * float(s) for (n, v), s in zip(self.values.items(), d)}

    @property
    def estimates(self) -> dict[str, dict]:
        """Per field: ``value`` and ``std`` in the field's unit, ``unit``, ``start``,
        ``relative_std``, ``at_bound``."""
        lo, hi = _bounds(self.fields, self.start.plant, self.start.rig)
        out = {}
        std = self.std
        for k, (name, value) in enumerate(self.values.items()):
            out[name] = {"value": value, "std": std[name], "unit": field_unit(name),
                         "start": self._start_value(name),
                         "relative_std": std[name] / value if value else None,
                         "at_bound": bool(min(self.theta[k] - lo[k], hi[k] - self.theta[k])
                                          < 1e-6)}
        return out

    def correlations(self) -> np.ndarray:
        return self.covariance.correlation()

    @property
    def warnings(self) -> list[str]:
        out = list(self.covariance.warnings)
        for name, e in self.estimates.items():
            if e["at_bound"]:
                out.append(f"{name} ended at its bound ({e['value']:.4g} {e['unit']}, a factor "
                           f"{MAX_FACTOR:g} from the start or the field's valid range): it is "
                           "not determined by these logs")
        return out

    @property
    def plant(self) -> PlantParams:
        changes = {n: v for n, v in self.values.items() if n not in RIG_FIELDS}
        return self.start.plant.replace(**changes)

    @property
    def rig(self) -> RigParams:
        changes = {n: v for n, v in self.values.items() if n in RIG_FIELDS}
        if not self.start.rig.is_ideal:
            if "y" in self.noise:
                changes["noise_position"] = self.noise["y"]
            p = [self.noise[c] for c in ("p1", "p2") if c in self.noise]
            if p:
                changes["noise_pressure"] = float(np.mean(p))
        return self.start.rig.replace(**changes)

    def params(self) -> ParamSet:
        return ParamSet(self.plant, self.rig, "identified")

    def params_toml(self) -> str:
        """``[plant]`` and ``[rig]`` tables of the identified model (read by every --params)."""
        from ..records import toml_dumps

        data = {"plant": self.plant.to_dict()}
        if not self.rig.is_ideal:
            data["rig"] = self.rig.to_dict()
        return ("# identified by ehopt identify from " + ", ".join(self.logs) + "\n"
                + toml_dumps(data))

    def spread_set(self):
        """3-sigma relative spreads (uniform) of the fitted fields, as a SpreadSet."""
        from ..robust.spreads import RIG_PARAMETERS, Spread, SpreadSet

        spreads = []
        for name, e in self.estimates.items():
            if name in RIG_FIELDS and name not in RIG_PARAMETERS:  # pragma: no cover
                continue
            rel = min(3.0 * e["relative_std"], SPREAD_CAP) if e["relative_std"] is not None \
                else SPREAD_CAP
            spreads.append(Spread(name, rel, "uniform"))
        return SpreadSet(tuple(spreads))

    def spread_toml(self) -> str:
        lines = ["# 3-sigma relative spreads of the identified parameters (ehopt identify)",
                 "[spread]", 'distribution = "uniform"']
        for s in self.spread_set().spreads:
            capped = "  # capped: 3 sigma exceeds it" if s.relative >= SPREAD_CAP else ""
            lines.append(f"{s.parameter} = {s.relative!r}{capped}")
        return "\n".join(lines) + "\n"

    # -- validation on another log --------------------------------------------------------------
    def predict(self, log: Log, *, segment: int = 50, continuity: str | None = None) -> Prediction:
        """The identified model on ``log`` (:func:`ehopt.identify.predict.predict`), with the
        fit's continuity by default."""
        return predict(log, self.params(), self.noise, segment=segment,
                       continuity=self.problem.continuity if continuity is None else continuity)

    # -- records ---------------------------------------------------------------------------------
    def to_json(self) -> dict:
        est = self.estimates
        return {
            "schema": 1,
            "logs": list(self.logs),
            "fields": list(self.fields),
            "estimates": est,
            "correlations": {"fields": list(self.fields),
                             "matrix": self.correlations().tolist()},
            "noise": dict(self.noise),
            "residual_rms": self.residual_rms,
            "identifiability": {
                "eigenvalues": self.covariance.eigenvalues.tolist(),
                "unidentifiable": list(self.covariance.weak),
                "start_check": dict(self.covariance.start_check),
            },
            "warnings": self.warnings,
            "initial_states": self.initial_states,
            "solver": {"status": self.status, "success": self.success,
                       "iterations": self.iterations, "solve_s": self.solve_s,
                       "objective": self.objective,
                       "compile_s": self.compile_s, "backend": self.backend},
            "wall_s": self.wall_s,
            "notes": list(self.notes),
        }


def _noise_from_residuals(pb: Problem, w, sigma, n_free: int) -> dict[str, float]:
    """Per channel: RMS of measured minus model over the rows, with the degrees of freedom the
    fit took shared among the channels in proportion to their rows."""
    rss = {c: 0.0 for c in sigma}
    count = {c: 0 for c in sigma}
    for lay, (traj, _, _) in zip(pb.layouts, pb.values(w)):
        for k, name in enumerate(CHANNELS):
            if name in sigma and name in lay.log.channels:
                err = lay.log.channels[name] - traj[k, :lay.log.n]
                rss[name] += float(np.sum(err**2))
                count[name] += lay.log.n
    total = sum(count.values())
    out = {}
    for name in sigma:
        dof = count[name] - n_free * count[name] / max(total, 1)
        out[name] = math.sqrt(rss[name] / max(dof, 1.0))
    return out


WINDOWS = (4, 1.0)
"""Coarse stage of a long fit: this many windows of this many seconds per log (logs shorter
than three times their total are fitted in one stage)."""


def _windows(log: Log) -> list[Log]:
    count, seconds = WINDOWS
    rows = int(round(seconds * log.rate))
    if log.n < 3 * count * rows:
        return []
    starts = np.linspace(0, log.n - rows, count).astype(int)
    return [log.window(int(s), int(s) + rows) for s in starts]


def _staged(pb: Problem, pre_spec: ModelSpec, logs, base, sigma, theta0, bounds, opts,
            max_iter, verbose, status=None):
    """States first, with the parameters held at ``theta0``, on the model without parameters
    (its sensitivities cost a third): the parameters' first step then starts from a trajectory
    that fits the data, not from finite-difference guesses of v and the spool. Then all."""
    pb.set_data(base, sigma)
    held = base.copy()
    nplant = len(PlantParams.names())
    names = PlantParams.names() + RigParams.names()
    for j, name in enumerate(pb.spec.fit):
        held[names.index(name)] *= math.exp(theta0[j])
    pre = Problem(pre_spec, logs, **opts)
    pre.set_data(held, sigma)
    none = np.zeros(0)
    guess = fill_states(pre, _plant_of(held, nplant))
    first = pre.solve(pre.pack(none, guess), (none, none), max_iter=max_iter, verbose=verbose,
                      progress=status)
    sol = pb.solve(pb.pack(theta0, first.states), bounds, max_iter=max_iter, verbose=verbose,
                   progress=status)
    return sol, first.iterations + sol.iterations, first.solve_s + sol.solve_s, (pre, first.w)


def _objective_at(pre: Problem, w, noise: dict[str, float]) -> float:
    """``pre``'s objective at ``w`` with the channels weighed by ``noise`` instead of the
    levels ``pre`` was solved with (the node states are not re-optimised for the new weights,
    so this is an upper bound of the cost at ``pre``'s parameters)."""
    total = 0.0
    for _, E, _ in pre.values(w):
        for c, name in enumerate(CHANNELS):
            if pre.sigma.get(name) and noise.get(name):
                total += float(np.sum((E[c] * pre.sigma[name] / noise[name]) ** 2))
    return 0.5 * total


def _plant_of(vector, n: int) -> PlantParams:
    return PlantParams(**dict(zip(PlantParams.names(), (float(v) for v in vector[:n]))))


def identify(logs: list[Log], params: ParamSet | None = None, fields=None, *,
             segment: int = 50, max_iter: int = 100, backend: str = "auto",
             verbose: bool = False, continuity: str = "no-position",
             status=None) -> IdentifyResult:
    """Fit plant and valve fields to one or more logs (jointly).

    Parameters
    ----------
    logs : list of Log
        From :func:`~ehopt.identify.load_log`; fitted jointly (shared parameters, one initial
        state each).
    params : ParamSet, optional
        Start values of every field and the valve's structure (``rig.valve_order``); the
        paper's plant with an ideal valve by default.
    fields : str or sequence of str, optional
        Fields to fit (``"bulk_modulus,leakage"`` or a tuple); default: the seven default spread
        parameters, plus the valve bandwidth and damping when the rig has a valve.
    segment : int
        Rows per shooting segment.
    max_iter : int
        IPOPT iterations (per pass).
    status : callable, optional
        Called with the objective after every IPOPT iteration of every pass
        (:class:`ehopt.identify.cost.FitStatus`: the command's status line).

    Returns
    -------
    IdentifyResult
    """
    start_time = time.perf_counter()
    params = ParamSet(PlantParams(), RigParams()) if params is None else params
    if not logs:
        raise InputError("LOG", "none", "at least one log")
    order = params.rig.valve_order
    if fields is None:
        fields = default_fields(order)
    elif isinstance(fields, str):
        fields = resolve_fields(fields, order)
    else:
        fields = resolve_fields(",".join(fields), order)
    parts = {log.u.shape[1] for log in logs}
    if len(parts) != 1:
        raise InputError("LOG", f"commands per row {sorted(parts)}",
                         "logs of one kind (all ehopt simulate rig logs of one rate, or all "
                         "plain logs)")
    m = parts.pop()
    step = max(log.step for log in logs)
    steps = steps_for(step, m)
    spec = ModelSpec(tuple(fields), order, parts=m, steps=steps)
    lo, hi = _bounds(spec.fit, params.plant, params.rig)
    pb = Problem(spec, logs, segment=segment, backend=backend, continuity=continuity)
    base = spec.base_vector(params.plant, params.rig)
    priors = [noise_prior(log) for log in logs]
    sigma = {c: float(np.median([p[c] for p in priors if c in p]))
             for c in CHANNELS if any(c in p for p in priors)}
    for c, s in list(sigma.items()):
        if not s > 0:
            raise InputError(f"LOG: column {c}", "a channel without noise",
                             "measured data (its third differences are all zero)")
    opts = {"segment": segment, "backend": backend, "continuity": continuity}
    pre_spec = ModelSpec((), order, parts=m, steps=steps)
    theta0 = np.zeros(len(spec.fit))
    iterations, solve_s = 0, 0.0
    windows = [w for log in logs for w in _windows(log)]
    if windows:
        # coarse to fine: the parameters first from a few windows of the logs (a fifth of the
        # rows), so that the expensive passes over whole logs start near the solution
        sub = Problem(spec, windows, **opts)
        sol, k, t, _ = _staged(sub, pre_spec, windows, base, sigma, theta0, (lo, hi), opts,
                            max_iter, verbose, status)
        theta0, iterations, solve_s = np.clip(sol.theta, lo, hi), k, t
    sol, k, t, at_theta0 = _staged(pb, pre_spec, logs, base, sigma, theta0, (lo, hi), opts,
                                   max_iter, verbose, status)
    iterations, solve_s = iterations + k, solve_s + t
    n_free = pb.n_w - pb.n_g
    noise = _noise_from_residuals(pb, sol.w, sigma, n_free)
    notes = []
    if max(max(noise[c] / sigma[c], sigma[c] / noise[c]) for c in sigma) > 1.25:
        notes.append("refitted with the noise levels of the first fit's residuals")
        pb.set_data(base, noise)
        sol = pb.solve(sol.w, (lo, hi), max_iter=max_iter, verbose=verbose, progress=status)
        iterations += sol.iterations
        solve_s += sol.solve_s
        noise = _noise_from_residuals(pb, sol.w, noise, n_free)
    pb.set_data(base, noise)
    cov = covariance(pb, sol.w, spec.fit)
    if not windows:
        # the first pass held the parameters at the start: the cost there, against the rise
        # the covariance predicts (a long log's first whole-log pass starts elsewhere)
        cov.check_start(sol.theta, _objective_at(*at_theta0, noise) - pb.objective(sol.w),
                        spec.fit)
    rms, trajectories, x0 = [], [], []
    for lay, (traj, _, _) in zip(pb.layouts, pb.values(sol.w)):
        log = lay.log
        rms.append({"log": log.name, **{name: float(np.sqrt(np.mean(
            (log.channels[name] - traj[k, :log.n]) ** 2)))
            for k, name in enumerate(CHANNELS) if name in log.channels}})
        trajectories.append(traj[:, :log.n])
        x0.append({"log": log.name,
                   **{n: float(v) for n, v in zip(spec.state_names, traj[:, 0])}})
    return IdentifyResult(
        fields=spec.fit, start=params, theta=sol.theta, covariance=cov, noise=noise,
        residual_rms=rms, status=sol.status, success=sol.success, iterations=iterations,
        solve_s=solve_s, wall_s=time.perf_counter() - start_time, compile_s=pb.compile_s,
        backend=pb.backend_detail, logs=[log.name for log in logs], trajectories=trajectories,
        initial_states=x0, problem=pb, w=sol.w, objective=pb.objective(sol.w),
        notes=notes + [log.note for log in logs],
    )
