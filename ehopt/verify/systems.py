"""Dynamical systems that Lyapunov claims are checked on.

``linear`` and ``expression`` systems are given entirely in the claim file. The controller systems
``step1``, ``step2`` and ``combined`` are the RBFSMESO closed loop written in its error coordinates
(s1, s2, e1 and the weight errors W~), with the quantities the controller cannot know (ESO error,
RBF approximation errors, d2, the alpha-dot error, the applied input) as bounded inputs::

    e1'  = s1 - (c_e1 + k1) e1
    s1'  = -mu s1 - (2/pi) eta1 atan(K1 s1) + d1~ + e3/m,  e3 = s2 - d_e2 s1 - (d_e1 - d_e2 c_e1) e1
    s2'  = W_f~' h - eps_f - (W_g~' h - eps_g) u - sw(s2) + d2 + delta   (paper: eta2 atan(K2 s2))
    W_f' = kappa_f s2 h,   W_g' = kappa_g s2 h u

(``combined`` lumps ``w = -eps_f + eps_g u + d2 + delta``; the corrected law adds ``-mu2 s2``,
uses ``(2/pi) eta2 atan(K2 s2)`` and the coupling ``-s1/(rho m)``.) These reduced forms are not
taken on trust: every builder *checks* them against the controller's own CasADi expressions, the
ones the simulator runs, at random physical states (time derivatives by automatic differentiation
along the true plant), and identifies the adaptive-law coefficients kappa from the controller's
code, so a sign error in the controller shows up in the claim. The result of each check is
recorded in the certificate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..controllers import get_controller
from ..controllers.rbf import RBFLayout
from ..errors import InputError
from ..params import PlantParams
from ..plant import design_f1, design_f2, design_g
from .identity import are_identically_zero

__all__ = ["System", "build_system", "SYSTEMS", "MODEL_ERROR_INPUTS"]

SYSTEMS = ("linear", "expression", "step1", "step2", "combined")
_CHECK_POINTS = 40

MODEL_ERROR_INPUTS = {
    "mass": ("true_mass", "acc_f"),
    "viscous_damping": ("true_viscous_damping", "vel_f"),
    "friction_amplitude": ("true_friction_amplitude", "fric_f"),
}
"""Plant parameters of the velocity equation a step-1 claim may quantify over a box: per field,
the input holding the true plant's value and the input holding the ESO-filtered signal it
multiplies (acceleration v', velocity v, friction shape tanh(v/v_f)). With the ESO's lumped
disturbance ``d1_eff = x2' - (x3/m - f1(x2))`` (nominal m, f1) the true plant enters s1' only
through ``d1~ = G d1_eff`` with ``d1_eff = f/m + (1 - m_t/m) v' + ((B - B_t) v + (A_f - A_ft)
tanh(v/v_f))/m`` (proven exactly below); ``G = 1 - w^3/(s + w)^3`` is the ESO's error filter, so
``d1~ = d1_tilde + (1 - true_mass/mass) acc_f + ((viscous_damping - true_viscous_damping) vel_f +
(friction_amplitude - true_friction_amplitude) fric_f)/mass`` with ``d1_tilde = G f/m``,
``acc_f = G v'``, ``vel_f = G v``, ``fric_f = G tanh(v/v_f)``."""


@dataclass(frozen=True)
class System:
    """States, bounded inputs and right-hand side ``x' = f(x, w)`` of a claim.

    Attributes
    ----------
    kind : str
        One of :data:`SYSTEMS`.
    states, inputs : tuple of str
        Names of the state and input variables.
    x, w : casadi.SX
        Their symbols (columns).
    f : casadi.SX
        Right-hand side.
    names : dict
        Everything a claim expression may refer to: state and input symbols, gains and plant
        parameters (as numbers).
    checks : dict
        Outcome of the reduction checks against the controller's expressions.
    """

    kind: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    x: ca.SX
    w: ca.SX
    f: ca.SX
    names: dict
    checks: dict = field(default_factory=dict)


def _syms(names) -> tuple[ca.SX, dict]:
    elems = [ca.SX.sym(n) for n in names]
    return (ca.vertcat(*elems) if elems else ca.SX(0, 1)), dict(zip(names, elems))


def build_system(spec: dict) -> System:
    """Build the system described by a claim's parsed tables.

    Parameters
    ----------
    spec : dict
        ``kind``, ``states`` (names in order), ``inputs`` (names), and per kind: ``matrix``
        (linear), ``dynamics`` (expression), ``controller``, ``gains``, ``plant``, ``rbf``,
        ``weights`` (controller systems).
    """
    kind = spec["kind"]
    if kind not in SYSTEMS:
        raise InputError("claim.system", kind, f"one of {', '.join(SYSTEMS)}")
    if kind == "linear":
        return _linear(spec)
    if kind == "expression":
        return _expression(spec)
    return _controller_system(spec)


def _linear(spec: dict) -> System:
    states = tuple(spec["states"])
    n = len(states)
    try:
        A = np.asarray(spec.get("matrix"), dtype=float)
    except (TypeError, ValueError, OverflowError):
        A = np.full((0, 0), np.nan)
    if A.shape != (n, n) or not np.all(np.isfinite(A)):
        raise InputError(
            "claim.matrix",
            spec.get("matrix"),
            f"a finite {n}x{n} matrix A (one row per state: {', '.join(states)})",
        )
    x, xs = _syms(states)
    w, ws = _syms(spec.get("inputs", ()))
    f = ca.mtimes(ca.DM(A), x)
    if w.numel():
        try:
            B = np.asarray(spec.get("input_matrix", np.zeros((n, w.numel()))), dtype=float)
        except (TypeError, ValueError, OverflowError):
            B = np.full((0, 0), np.nan)
        if B.shape != (n, w.numel()) or not np.all(np.isfinite(B)):
            raise InputError(
                "claim.input_matrix", spec.get("input_matrix"), f"a {n}x{w.numel()} matrix"
            )
        f = f + ca.mtimes(ca.DM(B), w)
    return System("linear", states, tuple(spec.get("inputs", ())), x, w, f, {**xs, **ws})


def _expression(spec: dict) -> System:
    from .expr import parse_expression

    dyn = spec.get("dynamics") or {}
    states = tuple(spec["states"])
    if set(dyn) != set(states):
        raise InputError(
            "claim.dynamics", sorted(dyn), f"one expression per state: {', '.join(states)}"
        )
    x, xs = _syms(states)
    w, ws = _syms(spec.get("inputs", ()))
    names = {**xs, **ws, **spec.get("constants", {})}
    f = ca.vertcat(*[parse_expression(dyn[s], names, field=f"dynamics.{s}") for s in states])
    return System("expression", states, tuple(spec.get("inputs", ())), x, w, f, names)


# -- controller systems --------------------------------------------------------------------------
def _controller_system(spec: dict) -> System:
    from ..derive import derive

    name = spec.get("controller", "rbfsmeso")
    ctrl = get_controller(name)
    if "rbf" in spec:
        ctrl = type(ctrl)(layout=RBFLayout.from_dict(spec["rbf"]))
    if not hasattr(ctrl, "layout"):
        raise InputError(
            "claim.controller",
            name,
            "an RBFSMESO controller (rbfsmeso, rbfsmeso-corrected, rbfsmeso-printed)",
        )
    gains = ctrl.gains_type.from_dict(spec.get("gains", {}), defaults=ctrl.default_gains())
    plant = PlantParams.from_dict(spec.get("plant", {}))
    G, P = gains.to_dict(), plant.to_dict()
    corrected = bool(getattr(ctrl, "corrected", False))
    d = derive(ctrl)
    kappa_f, kappa_g, kappa_check = _adaptive_coefficients(d, G, P)
    kind = spec["kind"]
    m = P["mass"]

    def switching(s2, g=G):
        if corrected:
            return g["mu2"] * s2 + (2 / math.pi) * g["eta2"] * ca.atan(g["K2"] * s2)
        return g["eta2"] * ca.atan(g["K2"] * s2)

    def s1_rate(e1, s1, s2, d1t, g=G, mass=m):
        e3 = s2 - g["d_e2"] * s1 - (g["d_e1"] - g["d_e2"] * g["c_e1"]) * e1
        return -g["mu"] * s1 - (2 / math.pi) * g["eta1"] * ca.atan(g["K1"] * s1) + d1t + e3 / mass

    n_nodes = ctrl.layout.size
    uncertain = _uncertain_fields(spec) if kind == "step1" else ()
    if kind == "step1":
        extra = tuple(n for f in uncertain for n in MODEL_ERROR_INPUTS[f])
        states, inputs = ("s1",), ("d1_tilde", "e3", *extra)
        x, xs = _syms(states)
        w, ws = _syms(inputs)
        s1 = xs["s1"]
        f = (
            -G["mu"] * s1
            - (2 / math.pi) * G["eta1"] * ca.atan(G["K1"] * s1)
            + ws["d1_tilde"]
            + ws["e3"] / m
        )
        for fld in uncertain:  # the ESO-filtered model error of a plant in the box
            true, sig = (ws[n] for n in MODEL_ERROR_INPUTS[fld])
            f += (1 - true / m) * sig if fld == "mass" else (P[fld] - true) * sig / m
    elif kind == "combined":
        states, inputs = ("e1", "s1", "s2"), ("d1_tilde", "w")
        x, xs = _syms(states)
        w, ws = _syms(inputs)
        e1, s1, s2 = xs["e1"], xs["s1"], xs["s2"]
        s2_rate = -switching(s2) + ws["w"]
        if corrected:
            s2_rate -= s1 / (G["rho_s2"] * m)
        f = ca.vertcat(
            s1 - (G["c_e1"] + G["k1"]) * e1, s1_rate(e1, s1, s2, ws["d1_tilde"]), s2_rate
        )
    else:  # step2
        wf = [f"wf_tilde_{j}" for j in range(n_nodes)]
        wg = [f"wg_tilde_{j}" for j in range(n_nodes)]
        hs = [f"h_{j}" for j in range(n_nodes)]
        states = ("s2", *wf, *wg)
        inputs = ("eps_f", "eps_g", "u", "d2", "delta", *hs)
        x, xs = _syms(states)
        w, ws = _syms(inputs)
        s2, u = xs["s2"], ws["u"]
        h = ca.vertcat(*[ws[n] for n in hs])
        wft = ca.vertcat(*[xs[n] for n in wf])
        wgt = ca.vertcat(*[xs[n] for n in wg])
        s2_rate = (
            ca.dot(wft, h)
            - ws["eps_f"]
            - (ca.dot(wgt, h) - ws["eps_g"]) * u
            - switching(s2)
            + ws["d2"]
            + ws["delta"]
        )
        f = ca.vertcat(s2_rate, kappa_f * s2 * h, kappa_g * s2 * h * u)
    checks = {"adaptive_law": kappa_check}
    if kind == "step2" and corrected:
        # the step-2 form omits the corrected law's coupling -s1/(rho m) and its model part of
        # f2_hat: it is not that controller's closed loop
        raise InputError("claim.controller", name, "a paper-faithful controller for a step2 claim "
                         "(rbfsmeso, rbfsmeso-printed); use a combined claim for the corrected law")
    # step 2: its s2' is combined's s2' = -SW(s2) + w (proven), with w written out by definitions
    checks["error_dynamics"] = _check_error_dynamics(
        d, G, P, s1_rate, switching, corrected, "step1" if kind == "step1" else "combined",
        **({"true_plant": True} if uncertain else {}),
    )
    if uncertain:
        checks["error_dynamics"]["uncertain_parameters"] = list(uncertain)
    if kind == "step2":
        checks["error_dynamics"]["assumptions"] += (
            "; step 2 writes w = W_f~' h - eps_f - (W_g~' h - eps_g) u + d2 + delta by the "
            "definitions W~ = W_hat - W*, eps_f = f2 - W_f*' h, eps_g = g - g_floor - W_g*' h, "
            "delta = (d_e2 - d alpha/d x2) d1~, with the projection of W_g inactive (W_g >= 0, so "
            "max(W_g, 0) = W_g) and W_g' the law before the projection")
    clash = sorted((set(xs) | set(ws)) & (set(G) | set(P)) | (set(G) & set(P)))
    if clash:  # a name two things answer to: refuse rather than let one silently win
        raise InputError("claim.controller", name, f"gains, parameters, states and inputs with "
                         f"distinct names ({', '.join(clash)} is used twice)")
    names = {**xs, **ws, **G, **P}
    return System(kind, states, inputs, x, w, f, names, checks)


def _uncertain_fields(spec: dict) -> tuple[str, ...]:
    """Velocity-equation fields a step-1 claim quantifies (both of their inputs listed)."""
    names = set(spec.get("inputs", ()))
    out = []
    for fld, pair in MODEL_ERROR_INPUTS.items():
        if pair[0] in names or pair[1] in names:
            missing = [n for n in pair if n not in names]
            if missing:
                raise InputError(f"inputs.{missing[0]}", None,
                                 f"a box for {' and '.join(pair)} together (the {fld} of a plant "
                                 "in the box and the ESO-filtered signal it multiplies)")
            out.append(fld)
    return tuple(out)


def _sample_physical(rng, d, P: dict, G: dict, law_states: list[str]) -> dict:
    """Random physical states, reference values and controller states, keyed by symbol name."""
    pm = 0.5 * (P["supply_pressure"] + P["return_pressure"])
    vals = {
        "y": rng.uniform(-0.012, 0.012),
        "v": rng.uniform(-0.08, 0.08),
        "p1": pm + rng.uniform(-6e6, 6e6),
        "p2": pm + rng.uniform(-6e6, 6e6),
        "t": rng.uniform(0, 20),
        "x1d": rng.uniform(-0.015, 0.015),
        "x1d_1": rng.uniform(-0.09, 0.09),
        "x1d_2": rng.uniform(-0.6, 0.6),
        "x1d_3": rng.uniform(-4, 4),
        "x1d_4": rng.uniform(-25, 25),
        "x1_hat": rng.uniform(-0.012, 0.012),
        "x2_hat": rng.uniform(-0.08, 0.08),
        "d1_hat": rng.uniform(-60, 60),
        "u_applied": rng.uniform(-5, 5),
    }
    # d's law state names (_law_state_names: slow to take per point); one draw of all the
    # weights gives the same numbers as one draw per weight
    weights = [name for name in law_states if name.startswith("w_")]
    for name, z in zip(weights, rng.normal(size=len(weights)).tolist()):
        vals[name] = z * 1e6 + (2e6 if name.startswith("w_g") else 0.0)
    for k, v in P.items():
        vals[f"nominal.{k}"] = v
    for k, v in G.items():
        vals[f"gains.{k}"] = v
    return vals


def _law_state_names(d) -> list[str]:
    return [s.name() for s in ca.vertsplit(d.law.state)]


def _evaluate(exprs: list, points: list[dict]) -> np.ndarray:
    """Each of ``exprs`` at each of ``points`` (symbol name -> value), shape (points, exprs):
    one Function for all points, evaluated column by column by ``map`` (the same double
    arithmetic as one call per point, without building a Function per point)."""
    out = ca.vertcat(*[ca.SX(e) for e in exprs])
    syms = ca.symvar(out)
    names = [s.name() for s in syms]
    missing = sorted({n for vals in points for n in names if n not in vals})
    if missing:
        raise RuntimeError(f"reduction check has no value for {missing}")
    f = ca.Function("check", [ca.vertcat(*syms)], [out])
    X = np.array([[vals[n] for n in names] for vals in points], dtype=float).T
    return np.asarray(f.map(len(points))(X), dtype=float).reshape(len(exprs), -1).T


def _adaptive_coefficients(d, G: dict, P: dict):
    """Identify kappa_f, kappa_g in W_f' = kappa_f s2 h and W_g' = kappa_g s2 h u from the code."""
    T = d.law.terms
    rng = np.random.default_rng(20261214)
    points, law_states = [], _law_state_names(d)
    for _ in range(_CHECK_POINTS):
        vals = _sample_physical(rng, d, P, G, law_states)
        vals["w_g_0"] = abs(vals.get("w_g_0", 1.0)) + 1.0  # inside the projection set
        points.append(vals)
    wf_dot, wg_dot, s2, h0 = _evaluate(
        [T["w_f2_dot"][0], T["w_g_dot_raw"][0], T["s2"], T["h"][0]], points).T
    u_app = np.array([vals["u_applied"] for vals in points])
    ratios_f = list(wf_dot / (s2 * h0))
    ratios_g = list(wg_dot / (s2 * h0 * u_app))
    kf, kg = float(np.median(ratios_f)), float(np.median(ratios_g))
    spread = max(
        float(np.max(np.abs(np.array(ratios_f) - kf))) / abs(kf),
        float(np.max(np.abs(np.array(ratios_g) - kg))) / abs(kg),
    )
    if spread > 1e-9:
        raise InputError(
            "claim.controller",
            d.controller.name,
            "an adaptive law of the form W' = kappa s2 h (u) (structure not found)",
        )
    # the sampled ratios only *identify* kappa; that the controller's laws are exactly
    # kappa s2 h_j (u) for every node j, at the claim's gains, is proven (identity.py)
    gains = d.inputs["gains"]
    at = ca.DM([G[n] for n in d.controller.gains_type.names()])
    u_app = d.inputs["u_applied"]
    laws = [
        pair
        for j in range(T["h"].numel())
        for pair in ((f"W_f{j}'", T["w_f2_dot"][j] - kf * T["s2"] * T["h"][j]),
                     (f"W_g{j}'", T["w_g_dot_raw"][j] - kg * T["s2"] * T["h"][j] * u_app))
    ]
    # one exact walk for all nodes (they share s2 and the gains), each law proven on its own
    subst = ca.vertsplit(ca.substitute(ca.vertcat(*[e for _, e in laws]), gains, at))
    unproven = [name for (name, _), pr in zip(laws, are_identically_zero(subst)) if not pr]
    if unproven:
        raise InputError(
            "claim.controller",
            d.controller.name,
            f"an adaptive law of the form W' = kappa s2 h (u) (not proven for {unproven[0]})",
        )
    return (
        kf,
        kg,
        {
            "kappa_f": kf,
            "kappa_g": kg,
            "points": _CHECK_POINTS,
            "max_relative_spread": spread,
            "derived_signs": bool(kf < 0 < kg),
            "proven": (f"W_f2' = kappa_f s2 h and W_g' = kappa_g s2 h u (before the projection) "
                       f"for all {T['h'].numel()} nodes, exactly at the claim's gains "
                       "(ehopt/verify/identity.py); the sampled ratios only identify kappa"),
        },
    )


def _check_error_dynamics(d, G, P, s1_rate, switching, corrected, kind, true_plant=False) -> dict:
    """Compare the reduced e1', s1', s2' with the controller's expressions along the true plant.

    The true plant is the design model: x2' = x3/m - f1 + d1 and x3' = g(u, x) u - f2 + d2 with
    the nominal parameters; d1, d2 are random; the valve input is the unsaturated law. The
    lumped input of ``combined`` is evaluated from
    its definition ``w = (f2_hat - f2) - (g_hat - g) u + d2 + (d_e2 - d alpha/d x2) d1~``.
    """
    T = d.law.terms
    x = d.inputs["x"]
    N = dict(zip(PlantParams.names(), ca.vertsplit(d.inputs["nominal"])))
    Gs = dict(zip(d.controller.gains_type.names(), ca.vertsplit(d.inputs["gains"])))
    r = ca.vertsplit(d.inputs["reference"])
    d1, d2 = ca.SX.sym("d1_true"), ca.SX.sym("d2_true")
    u = d.law.u  # unsaturated: the reduced form assumes g_hat u equals the law's bracket
    x3 = T["x3"]
    x2_dot = x3 / N["mass"] - design_f1(x[1], N) + d1
    lumped = None
    if true_plant:
        # a true plant with its own mass, damping and friction (symbols) and the rod force f:
        # the controller's s1 must see it only through the ESO's lumped disturbance d1_eff
        Tm, TB, TA = (ca.SX.sym(f"true.{k}") for k in MODEL_ERROR_INPUTS)
        force = ca.SX.sym("load_force")
        shape = ca.tanh(x[1] / N["friction_velocity"])
        x2_dot = (x3 - TB * x[1] - TA * shape + force) / Tm
        d1_eff = x2_dot - (x3 / N["mass"] - design_f1(x[1], N))
        lumped = (d1_eff, force / N["mass"] + (1 - Tm / N["mass"]) * x2_dot
                  + ((N["viscous_damping"] - TB) * x[1]
                     + (N["friction_amplitude"] - TA) * shape) / N["mass"])
    g_true = design_g(u, x[0], x[2], x[3], N)
    f2_true = design_f2(x[0], x[1], x3, N)
    x3_dot = g_true * u - f2_true + d2
    A = N["area"]
    p_dot = x3_dot / A  # only p1 - p2 matters for every term checked here
    eso, eso_dot = T["eso_state"], ca.substitute(T["eso_dot"], d.inputs["u_applied"], u)
    deps = ca.vertcat(x[0], x[1], x[2], x[3], eso, *r[:4])
    rates = ca.vertcat(x[1], x2_dot, p_dot / 2, -p_dot / 2, eso_dot, *r[1:5])

    def rate(e):
        return ca.jtimes(ca.substitute(e, d.inputs["u_applied"], u), deps, rates)

    e1, s1, s2 = T["e1"], T["s1"], T["s2"]
    d1t = (d1 if lumped is None else lumped[0]) - T["d1_hat"]
    # reduced forms in the *symbolic* gains and mass, so they are also checked at random gains,
    # where every term (even one negligible at the claim's gains) changes the result
    reduced = [s1 - (Gs["c_e1"] + Gs["k1"]) * e1, s1_rate(e1, s1, s2, d1t, Gs, N["mass"])]
    full = [rate(e1), rate(s1)]
    if kind == "combined":
        w_lumped = (
            (T["f2_hat"] - f2_true)
            - (T["g_hat"] - g_true) * u
            + d2
            + (Gs["d_e2"] - T["alpha_gradient_x2"]) * d1t
        )
        red2 = -switching(s2, Gs) + w_lumped
        if corrected:
            red2 -= s1 / (Gs["rho_s2"] * N["mass"])
        reduced.append(ca.substitute(red2, d.inputs["u_applied"], u))
        full.append(rate(s2))
    # the proof: each difference full - reduced is identically zero as a rational function of
    # opaque atoms (atan(K1 s1), the valve's roots, the RBF basis, ...), in the *symbolic* gains
    # and plant parameters, with exact rational arithmetic (identity.py); nothing sampled
    checked = ["e1'", "s1'"] + (["s2'"] if kind == "combined" else [])
    if lumped is not None:  # the decomposition of d1_eff the claim's model-error inputs rest on
        checked.append("d1_eff")
        full.append(lumped[0])
        reduced.append(lumped[1])
    proofs = are_identically_zero([a - b for a, b in zip(full, reduced)])
    proven = [n for n, pr in zip(checked, proofs) if pr]
    # the sampled comparison stays as an independent guard (of the proof machinery itself)
    rng = np.random.default_rng(42)
    points, law_states = [], _law_state_names(d)
    for k in range(2 * _CHECK_POINTS):
        gains = (
            G
            if k < _CHECK_POINTS
            else {
                name: value
                * 10 ** (rng.uniform(-14, 0) if name == "rho_s2" else rng.uniform(-2, 2))
                for name, value in G.items()
            }
        )
        vals = _sample_physical(rng, d, P, gains, law_states)
        vals.update({"d1_true": rng.uniform(-60, 60), "d2_true": rng.uniform(-1e6, 1e6)})
        if lumped is not None:
            vals.update({"load_force": rng.uniform(-1e5, 1e5)})
            vals.update({f"true.{k}": P[k] * rng.uniform(0.5, 1.5) for k in MODEL_ERROR_INPUTS})
        points.append(vals)
    a, b = _evaluate(full, points), _evaluate(reduced, points)
    worst = 0.0
    for fa, fb in zip(a.ravel().tolist(), b.ravel().tolist()):
        scale = max(abs(fa), abs(fb), 1e-300)
        worst = max(worst, abs(fa - fb) / scale)
    if worst > 1e-9:
        raise InputError(
            "claim.system",
            kind,
            f"error dynamics that match the controller (largest relative mismatch {worst:.3g})",
        )
    assumptions = ("the plant is the design model with the nominal parameters (x2' = x3/m - "
                   "f1 + d1, x3' = g(u, x) u - f2 + d2, d1 and d2 the lumped disturbances); "
                   "the valve input is the unsaturated law"
                   + ("; in s2' the lumped input w is by definition (f2_hat - f2) - (g_hat - "
                      "g) u + d2 + (d_e2 - d alpha/d x2) d1~" if kind == "combined" else ""))
    if lumped is not None:
        assumptions = (
            "the true plant's velocity equation is x2' = (A p_L - B_t x2 - A_ft tanh(x2/v_f) + "
            "f)/m_t with the true mass, damping and friction amplitude as symbols (area and v_f "
            "the nominal ones), any pressure equation; the ESO estimates d1_eff = x2' - (x3/m - "
            "f1(x2)) with the nominal m, f1, and d1_eff = f/m + (1 - m_t/m) x2' + ((B - B_t) x2 "
            "+ (A_f - A_ft) tanh(x2/v_f))/m (proven); the claim's inputs are its ESO-filtered "
            "parts, d1~ = G d1_eff with G = 1 - w^3/(s + w)^3 linear and the true parameters "
            "constant in time (d1_tilde = G f/m, acc_f = G x2', vel_f = G x2, fric_f = G "
            "tanh(x2/v_f)); the valve input is the unsaturated law")
    return {
        "checked": checked,
        "proven": proven,
        "evidence_only": [n for n in checked if n not in proven],
        "method": ("each reduced right-hand side minus the time derivative automatic "
                   "differentiation derives from the controller's own expressions is identically "
                   "zero as a rational function of opaque atoms, in symbolic gains and plant "
                   "parameters, exact rational arithmetic (ehopt/verify/identity.py)"),
        "assumptions": assumptions,
        "sampled_guard": {"points": 2 * _CHECK_POINTS, "random_gains": True,
                          "max_relative_mismatch": worst},
    }
