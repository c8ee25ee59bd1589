"""Adaptation gains as decision variables of a robust tune (``rbfsmeso-adaptive``).

The LMI route's frozen-time models hold the RBF weights constant (docs/tuning.md), so the
adaptation gains ``gamma_f2`` and ``gamma_g`` have no gradient there: when the analysis finds a
plant on which the learning itself breaks a constraint (on the low-flow-gain corners the law
learns the lower flow gain and asks for the whole valve opening, |u| at the 10 V limit), no LMI
step removes it. :func:`scale_adaptation` is the 1-D search the robust loop then runs: a common
factor on both adaptation gains, tried largest first (:data:`SCALES`, as
``studies/adaptive_gains.py`` sweeps it; 0 is no learning), each scale simulated on every plant
of the working set and every scenario; the largest that meets every constraint of the working
set (max |e1|, |u|, pressures, completed runs) is kept. Less learning costs tracking error (the
law falls back towards the corrected law's nominal ``g_hat``), so the search stops at the first
scale that passes.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ADAPTATION", "SCALES", "AdaptationSearch", "adaptation_names", "scale_adaptation",
           "removable"]

ADAPTATION = ("gamma_f2", "gamma_g")
"""The adaptation gains a common scale multiplies (sigma-modification and projection kept)."""
SCALES = (1.0, 0.5, 0.25, 0.1, 0.05, 0.0)
"""Factors on the current adaptation gains, tried in this order (1: as they are)."""


@dataclass(frozen=True)
class AdaptationSearch:
    """The outcome of :func:`scale_adaptation`.

    Attributes
    ----------
    scale : float or None
        The factor kept (None: no factor met every constraint; ``gains`` are then the input's).
    gains : Record
        The gains with the adaptation gains scaled by ``scale``.
    tries : tuple of dict
        Per factor tried: ``scale``, the violated constraints' names, the worst max |e1| [m] and
        max |u| [V] over the working set.
    message : str
        One status line.
    """

    scale: float | None
    gains: object
    tries: tuple
    message: str

    def to_dict(self) -> dict:
        return {"scale": self.scale, "tries": list(self.tries), "message": self.message,
                **{n: getattr(self.gains, n) for n in ADAPTATION if n in self.gains.names()}}


def adaptation_names(problem, gains) -> tuple[str, ...]:
    """The adaptation gains of ``gains`` that are not decisions of ``problem`` (nonzero ones)."""
    return tuple(n for n in ADAPTATION if n in gains.names() and n not in problem.names
                 and getattr(gains, n) > 0)


def removable(binding: str) -> bool:
    """Whether a binding constraint is one a smaller adaptation gain can remove (simulated
    error, input, pressures, a failed run; not the loop bandwidth or the certificate)."""
    return binding.startswith(("simulated max |e1|", "max |u|", "pressures", "simulation"))


def scale_adaptation(working: list, gains, evaluator, scales=SCALES) -> AdaptationSearch:
    """The largest factor of ``scales`` on the adaptation gains of ``gains`` that meets every
    constraint on every plant of ``working`` (each a :class:`TuningProblem`, the nominal first).

    Each factor costs one fine-grid run per plant and scenario (``evaluator(gains, plant)``).
    """
    from .run import _set_violations

    names = [n for n in ADAPTATION if n in gains.names()]
    tries = []
    for f in scales:
        g = gains.replace(**{n: getattr(gains, n) * f for n in names})
        evals = [evaluator(g, pb) for pb in working]
        viol = _set_violations(working, evals, {})
        tries.append({"scale": f, "violations": [v[0] for v in viol],
                      "max_abs_error_m": max(e.max_abs_error_m for es in evals for e in es),
                      "max_abs_u": max(e.max_abs_u for es in evals for e in es)})
        if not viol:
            vals = ", ".join(f"{n} {getattr(g, n):.3g}" for n in names)
            msg = (f"adaptation gains x{f:g} ({vals}): the largest of "
                   f"{', '.join(f'{s:g}' for s in scales)} that meets every constraint on the "
                   f"{len(working)} plant(s) of the set (the LMI models freeze the RBF weights, "
                   f"so the LMI route cannot move them)")
            return AdaptationSearch(f, g, tuple(tries), msg)
    msg = (f"adaptation gains: no factor of {', '.join(f'{s:g}' for s in scales)} meets every "
           f"constraint on the {len(working)} plant(s) of the set (at 0: "
           f"{', '.join(tries[-1]['violations'])})")
    return AdaptationSearch(None, gains, tuple(tries), msg)
