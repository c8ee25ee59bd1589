"""A start that needs no hand: slow every loop of the law by a common factor until it works.

The hand-chosen defaults of the backstepping laws limit-cycle on the rig preset (their s2 loop
runs at 15,700 1/s against a 628 rad/s valve, and ``rho_s2 = 1e-13`` passes the position noise to
u through the coupling ``-s1/(rho_s2 m)``). :func:`stabilising_start` scales every designed rate
(``k1, c_e1, mu, eta1, mu2, K2, omega_e``: the e1 filter, the s1 and s2 loops and the ESO, see
:func:`ehopt.tune.formulation.designed_rates`) by a factor ``c`` and the coupling gain
``1/rho_s2`` by ``c^2`` (it multiplies s1 into the s2 loop, a product of two rates), starting
from the ``c`` that brings the fastest rate under the loop-bandwidth limit and halving it until
the frozen-time linearised loop is stable at every operating point of both scenarios, every run
completes and no run sits at the input limit (a limit cycle). Each try costs one fine run per
scenario and one linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .formulation import (
    DEFAULT_VARY,
    Decision,
    Evaluator,
    TuningProblem,
    designed_rates,
    loop_bandwidth,
)
from .linear import build_linear_model
from .models import ModelSet

__all__ = ["StartReport", "start_works", "stabilising_start", "slowed", "capped", "set_start"]

MAX_HALVINGS = 8
SATURATED = 0.999
"""A run whose max |u| reaches this fraction of the input limit is taken as limit-cycling."""


@dataclass
class StartReport:
    """What was done to the start gains (``factor`` 1 and ``changed`` False: nothing)."""

    changed: bool
    factor: float
    tries: list
    message: str

    def to_dict(self) -> dict:
        return {"changed": self.changed, "factor": self.factor, "tries": self.tries,
                "message": self.message}


_LOOP_GAINS = {"e1": ("k1", "c_e1"), "s1": ("mu", "eta1"), "s2": ("mu2", "K2")}
ESO_RATIO = 2.0
"""The ESO's bandwidth is capped at this multiple of the loops' cap (it must stay faster than the
loops it serves, and the noise it passes grows as omega_e^2)."""


def slowed(gains, factor: float):
    """``gains`` with every designed rate times ``factor`` and ``rho_s2`` over ``factor^2``."""
    names = [n for n in DEFAULT_VARY if n in gains.names()]
    changes = {n: getattr(gains, n) * factor for n in names}
    if "rho_s2" in gains.names():
        changes["rho_s2"] = gains.rho_s2 / factor**2
    return gains.replace(**changes)


def capped(gains, cap: float):
    """``gains`` with every designed loop rate above ``cap`` [1/s] slowed onto it (its two gains
    by a common factor), omega_e at most ``ESO_RATIO cap``, and ``rho_s2`` over the square of the
    s2 loop's factor. Loops already below the cap keep their gains."""
    rates = designed_rates(gains.to_dict())
    changes = {}
    for loop, names in _LOOP_GAINS.items():
        if rates[loop] > cap:
            f = cap / rates[loop]
            changes.update({n: getattr(gains, n) * f for n in names if n in gains.names()})
            if loop == "s2" and "rho_s2" in gains.names():
                changes["rho_s2"] = gains.rho_s2 / f**2
    if gains.omega_e > ESO_RATIO * cap:
        changes["omega_e"] = ESO_RATIO * cap
    return gains.replace(**changes) if changes else gains


def start_works(problem: TuningProblem, gains, evaluator: Evaluator, lm=None) -> tuple[bool, dict]:
    """Whether ``gains`` is a usable start: every run completes below the input limit, and the
    linearised loop is stable at the operating points of every scenario."""
    evals = evaluator(gains)
    limit = SATURATED * problem.plant.input_limit
    runs_ok = all(e.status == "ok" and e.max_abs_u < limit for e in evals)
    stable = False
    if runs_ok:
        lm = lm or build_linear_model(problem.controller, problem.rig)
        stable = bool(ModelSet(replace(problem, start=gains), evals, lm)(gains).stable)
    info = {"runs_pass": runs_ok, "linear_stable": stable,
            "max_abs_error_m": [e.max_abs_error_m for e in evals],
            "max_abs_u": [e.max_abs_u for e in evals], "status": [e.status for e in evals]}
    return runs_ok and stable, info


def _with_start(problem: TuningProblem, gains) -> TuningProblem:
    """The problem started at ``gains``, each decision's range stretched to contain it."""
    vary = tuple(Decision(d.name, min(d.lo, getattr(gains, d.name)),
                          max(d.hi, getattr(gains, d.name))) for d in problem.vary)
    return replace(problem, start=gains, vary=vary)


def stabilising_start(problem: TuningProblem, evaluator: Evaluator | None = None,
                      lm=None) -> tuple[TuningProblem, StartReport]:
    """The problem with a start that works (see the module docstring), and what was done."""
    ev = evaluator or Evaluator(problem)
    lm = lm or build_linear_model(problem.controller, problem.rig)
    ok, info = start_works(problem, problem.start, ev, lm)
    tries = [{"factor": 1.0, **info}]
    if ok:
        return problem, StartReport(False, 1.0, tries, "start gains used as given")
    wl = problem.loop_bandwidth_max
    bw = loop_bandwidth(problem.start)
    cap = 0.9 * wl if wl is not None else 0.5 * bw
    for _ in range(MAX_HALVINGS):
        g = capped(problem.start, cap)
        ok, info = start_works(problem, g, ev, lm)
        tries.append({"cap_rad_s": cap, "gains": g.to_dict(), **info})
        if ok:
            why = ("runs fail" if not tries[0]["runs_pass"] else "linearised loop unstable")
            slow = {k: f"{v:.3g}" for k, v in designed_rates(g.to_dict()).items()}
            msg = (f"start: the given gains do not work on this plant ({why}); every loop "
                   f"faster than {cap:.3g} 1/s slowed onto it (rates e1/s1/s2 now "
                   f"{slow['e1']}/{slow['s1']}/{slow['s2']} 1/s, omega_e {g.omega_e:.3g} rad/s,"
                   f" rho_s2 {g.rho_s2:.3g}): linearised loop stable, runs pass")
            return _with_start(problem, g), StartReport(True, cap / bw, tries, msg)
        cap *= 0.5
    msg = (f"start: no loop-rate cap down to {cap * 2:.3g} 1/s gave a stable linearised loop "
           f"with passing runs; tuning from the given gains")
    return problem, StartReport(False, 1.0, tries, msg)


def set_start(working: list[TuningProblem], gains, evaluator: Evaluator,
              lm=None) -> tuple[object, StartReport]:
    """``gains`` slowed (as :func:`stabilising_start`, by loop-rate caps halved from the
    fastest rate) until they work on every plant of a robust round's working set.

    The LMI route steps from frozen models along the start's runs: on a plant where those runs
    fail (a chamber pressure out of range, a limit cycle) there is no trajectory to linearise
    at, and the solve returns the start unchanged. A round that adds such plants is therefore
    started from the previous gains capped until every run of the set completes below the input
    limit and the linearised loop is stable on each plant; gains that already work are kept.
    """
    lm = lm or build_linear_model(working[0].controller, working[0].rig)

    def works(g):
        oks = [start_works(replace(pb, start=g), g, lambda x, pb=pb: evaluator(x, pb), lm)
               for pb in working]
        return all(ok for ok, _ in oks), [info for _, info in oks]

    ok, infos = works(gains)
    tries = [{"factor": 1.0, "plants": infos}]
    if ok:
        return gains, StartReport(False, 1.0, tries, "round start used as given")
    bw = loop_bandwidth(gains)
    cap = 0.9 * bw
    for _ in range(MAX_HALVINGS):
        g = capped(gains, cap)
        ok, infos = works(g)
        tries.append({"cap_rad_s": cap, "gains": g.to_dict(), "plants": infos})
        if ok:
            return g, StartReport(True, cap / bw, tries,
                                  f"round start: the previous gains fail on a plant of the set; "
                                  f"every loop faster than {cap:.3g} 1/s slowed onto it")
        cap *= 0.5
    return gains, StartReport(False, 1.0, tries, "round start: no loop-rate cap made the gains "
                                                 "work on every plant of the set; used as given")
