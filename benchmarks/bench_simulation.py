"""Benchmark ehopt's compiled simulator against scipy and python-control (issue "fast simulator").

Usage::

    python benchmarks/bench_simulation.py --out DIR [--short]

Writes ``DIR/simulation_benchmark.json`` (machine, every wall time, accuracy, ratios, memory, date)
and ``DIR/simulation_benchmark.md`` (a small table a README can quote) and prints the table.

What is measured, on the high-speed scenario (20 s; ``--short``: 1 s):

* **PID loop** (kp = 1500, ki = 10, kd = 0, default :class:`~ehopt.params.PlantParams`, valve
  saturation): ehopt RK4 at dt = 1e-4 and 1e-5 (and 5e-4, the step whose error is comparable with
  LSODA's at rtol 1e-8); ``scipy.integrate.solve_ivp(method="LSODA", rtol=1e-8)`` with a right-hand
  side written here from the equations in plain Python/numpy (:func:`numpy_pid_rhs`, independent
  of ehopt's CasADi model, so it doubles as a cross-check) and with ehopt's CasADi Function called
  from Python; ``control.input_output_response`` on the numpy right-hand side. Accuracy is max |dy|
  against a tight reference (LSODA, rtol 1e-12, numpy model), itself checked against DOP853.
* **rbfsmeso-corrected loop** (61 states): ehopt RK4 vs solve_ivp LSODA on the CasADi Function,
  without and with the exact CasADi Jacobian.
* **The C limit** (issue 17 point 2): the PID loop written by hand in C (``hand_pid.c``, RK4,
  the same 11 values recorded per 1 kHz sample), compiled here with the system compiler, against
  ``Simulator.run`` at dt = 1e-3 and 1e-4, timed alternately (wall and CPU time) and checked to
  compute the same trajectory; targets 2x and 1.3x.
* **Peak memory** (``ru_maxrss``) of a fresh process running the PID loop at dt = 1e-5, and of a
  process that only imports ehopt and casadi.

Compile time is measured once with an empty compile cache (a fresh ``EHOPT_CACHE_DIR``) and
reported apart from the run times; ratios compare run times only. ``--short`` keeps the configured
cache (``compile_cache`` in the JSON), so its compile times are 0 for libraries found there.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import casadi as ca
import control
import numpy as np
import scipy
from scipy.integrate import solve_ivp

import ehopt
from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import PIDGains, get_controller
from ehopt.jit import compiler
from ehopt.records import atomic_write_text

SCENARIO = "high-speed"
OUTPUT_DT = 1e-3
PID_GAINS = PIDGains(kp=1500.0, ki=10.0, kd=0.0)
RTOL = 1e-8
REFERENCE_RTOL = 1e-12
UM = 1e6  # micrometres per metre
ACCURACY_UM = 1.0  # the accuracy target for the speed comparison

# Absolute tolerances of the PID loop states y, v, p1, p2, z = int(e) dt. Each is about 1e-8 of
# the state's scale, like rtol, but far below what matters for the position:
#   y  1e-10 m      0.1 nm, 1e-4 of the 1 um accuracy target;
#   v  1e-9 m/s     peak reference speed 0.094 m/s;
#   p  1e-2 Pa      pressures are 0.3-28 MPa, so rtol (0.003-0.3 Pa) dominates anyway; 1e-2 Pa
#                   on A = 0.01 m^2 is 1e-4 N against 120 kN of load;
#   z  1e-12 m s    z is at most ~1e-3 m s and enters u as ki z = 10 z V: 1e-11 V.
# A scalar atol cannot serve states 10^9 apart in scale (1e-10 would ask for 1e-18 relative
# accuracy of the pressures; 1e-2 would ignore the position).
PID_ATOL = np.array([1e-10, 1e-9, 1e-2, 1e-2, 1e-12])

# The reference run tightens rtol by 1e-4, so the absolute tolerances shrink by the same factor.
REFERENCE_ATOL_FACTOR = REFERENCE_RTOL / RTOL


def _log(message: str) -> None:
    # progress goes to stderr so that stdout carries only the Markdown table
    print(message, file=sys.stderr, flush=True)


# -- independent numpy model ---------------------------------------------------------------------
def numpy_pid_rhs(plant: PlantParams, gains: PIDGains, scenario) -> Callable:
    """Closed-loop right-hand side ``f(t, x)`` of truth plant + PID, in plain Python.

    Written from the equations, not from ehopt's CasADi expressions: chamber volumes
    ``V1 = V01 + A y``, ``V2 = V02 - A y``; orifice flows ``Q = k_u u sr(dp)`` with
    ``sr(dp) = dp / (dp^2 + delta^2)^(1/4)`` and ``k_u = sqrt(2) Cd w / sqrt(rho) k_i``; for
    ``u >= 0`` chamber 1 is fed from supply and chamber 2 drains to return, the reverse for
    ``u < 0``; cross-port leakage ``Ct p_L``; friction ``A_f tanh(v / v_f)``; reference
    ``x1d = a sin(2 pi f t)(1 - exp(-c t^3))`` and its derivative; load
    ``f = load_sign [F_s (1 - exp(-r (t - t_s)^3)) [t >= t_s] + F_w sin(2 pi f_w t) [t >= t_w]]``;
    PID ``u = kp e + ki z + kd e'`` on ``e = x1d - y`` with ``z' = e``, clipped to ``[-u_max,
    u_max]``.

    Parameters
    ----------
    plant : PlantParams
        True plant.
    gains : PIDGains
        PID gains.
    scenario : Scenario
        Reference and load.

    Returns
    -------
    callable
        ``f(t, x) -> ndarray`` for ``x = [y, v, p1, p2, z]`` in m, m/s, Pa, Pa, m s.
    """
    # Unpack into locals once: attribute look-ups per call would dominate a Python RHS.
    A, V01, V02 = plant.area, plant.volume_1, plant.volume_2
    m, B, beta, Ct = plant.mass, plant.viscous_damping, plant.bulk_modulus, plant.leakage
    ku = (math.sqrt(2.0) * plant.discharge_coefficient * plant.area_gradient
          / math.sqrt(plant.density) * plant.spool_gain)
    ps, pr = plant.supply_pressure, plant.return_pressure
    Af, vf, umax = plant.friction_amplitude, plant.friction_velocity, plant.input_limit
    delta2 = plant.orifice_transition**2
    a, w, c = scenario.amplitude, 2 * math.pi * scenario.frequency, scenario.softstart_rate
    Fs, ts, r = scenario.load_step, scenario.load_step_start, scenario.load_step_rate
    Fw, ww, tw = scenario.load_sine, 2 * math.pi * scenario.load_sine_frequency, \
        scenario.load_sine_start
    sign = scenario.load_sign
    kp, ki, kd = gains.kp, gains.ki, gains.kd
    # math's scalar functions are several times faster than numpy ufuncs on Python floats
    sqrt, exp, sin, cos, tanh = math.sqrt, math.exp, math.sin, math.cos, math.tanh

    def sr(dp: float) -> float:
        return dp / sqrt(sqrt(dp * dp + delta2))

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        y, v, p1, p2, z = x
        decay = exp(-c * t**3)
        s = sin(w * t)
        x1d = a * s * (1.0 - decay)
        x1d_dot = a * (w * cos(w * t) * (1.0 - decay) + s * 3.0 * c * t * t * decay)
        e = x1d - y
        u = kp * e + ki * z + kd * (x1d_dot - v)
        u = min(max(u, -umax), umax)
        if u >= 0:
            lam1, lam2 = sr(ps - p1), sr(p2 - pr)
        else:
            lam1, lam2 = sr(p1 - pr), sr(ps - p2)
        tau = t - ts
        f_d = (Fs * (1.0 - exp(-r * tau**3)) if tau >= 0 else 0.0) \
            + (Fw * sin(ww * t) if t >= tw else 0.0)
        pl = p1 - p2
        return np.array([
            v,
            (A * pl - B * v - Af * tanh(v / vf) + sign * f_d) / m,
            beta / (V01 + A * y) * (-A * v - Ct * pl + ku * u * lam1),
            beta / (V02 - A * y) * (A * v + Ct * pl - ku * u * lam2),
            e,
        ])

    return rhs


def casadi_rhs(sim: Simulator, p: np.ndarray) -> Callable:
    """``f(t, x)`` calling the closed loop's CasADi Function from Python, as a user might."""
    f = sim.loop.rhs
    p_dm = ca.DM(p)  # converting p once per call would add ~10 us to every evaluation

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return f(x, t, p_dm).full().ravel()

    return rhs


def casadi_jacobian(sim: Simulator, p: np.ndarray) -> Callable:
    """Exact Jacobian ``J(t, x) = d rhs / dx`` from the loop's symbols (free with CasADi)."""
    sym = sim.loop.symbols
    jac = ca.Function("rhs_jacobian", [sym["x"], sym["t"], sym["p"]],
                      [ca.jacobian(sym["xdot"], sym["x"])])
    p_dm = ca.DM(p)

    def J(t: float, x: np.ndarray) -> np.ndarray:
        return jac(x, t, p_dm).full()

    return J


# -- helpers -------------------------------------------------------------------------------------
def _best_of(fn: Callable, repeats: int):
    """Run ``fn`` ``repeats`` times; (best wall time, all wall times, last return value)."""
    walls, out = [], None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - start)
    return min(walls), walls, out


def _max_dy(y: np.ndarray, ref: np.ndarray, t: np.ndarray) -> dict:
    """max |y - ref| in micrometres and where it occurs."""
    if y.shape != ref.shape or not np.all(np.isfinite(y)):
        return {"max_abs_dy_um": float("nan"), "at_t_s": float("nan")}
    d = np.abs(y - ref)
    k = int(np.argmax(d))
    return {"max_abs_dy_um": float(d[k] * UM), "at_t_s": float(t[k])}


def _ehopt_case(controller: str, dt: float, plant, gains, scenario, duration: float,
                repeats: int) -> tuple[dict, object]:
    """Compile with the (empty) cache, build again from the cache, then time ``.run``."""
    cold = Simulator(controller, dt=dt, method="rk4")
    warm = Simulator(controller, dt=dt, method="rk4")
    best, walls, res = _best_of(lambda: warm.run(plant, gains, scenario, duration=duration),
                                repeats)
    row = {
        "method": "rk4", "dt": dt, "status": res.status, "backend": warm.backend,
        "steps": res.info["steps"], "wall_s": best, "wall_s_all": walls,
        "inner_wall_s": res.info["wall_s"],
        "compile_s": cold.compile_s, "setup_s": cold.setup_s, "setup_cached_s": warm.setup_s,
    }
    return row, res


def _ivp_case(rhs: Callable, x0: np.ndarray, t_eval: np.ndarray, repeats: int, *, method: str,
              rtol: float, atol: np.ndarray, jac: Callable | None = None) -> tuple[dict, object]:
    """Time ``solve_ivp`` on the output grid; (row for the JSON, last solution)."""
    kwargs = {} if jac is None else {"jac": jac}
    best, walls, sol = _best_of(
        lambda: solve_ivp(rhs, (t_eval[0], t_eval[-1]), x0, method=method, t_eval=t_eval,
                          rtol=rtol, atol=atol, **kwargs), repeats)
    row = {"method": method, "rtol": rtol, "atol": atol.tolist() if atol.size <= 8 else
           _atol_summary(atol), "exact_jacobian": jac is not None, "status": int(sol.status),
           "message": str(sol.message), "nfev": int(sol.nfev), "njev": int(sol.njev),
           "wall_s": best, "wall_s_all": walls}
    return row, sol


def _atol_summary(atol: np.ndarray) -> dict:
    values, counts = np.unique(atol, return_counts=True)
    return {f"{v:g}": int(n) for v, n in zip(values, counts, strict=True)}


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 and math.isfinite(a) and math.isfinite(b) else float("nan")


# -- PID loop ------------------------------------------------------------------------------------
def bench_pid(duration: float, repeats: dict) -> dict:
    """All PID measurements: ehopt, solve_ivp (numpy and CasADi RHS), python-control, accuracy.

    Parameters
    ----------
    duration : float
        Simulated time [s].
    repeats : dict
        Repeats per family (``ehopt``, ``scipy``, ``control``); the best wall time is kept.

    Returns
    -------
    dict
        The ``pid`` block of the JSON.
    """
    plant, scenario, gains = PlantParams(), load_scenario(SCENARIO), PID_GAINS
    n = round(duration / OUTPUT_DT)
    t_eval = np.linspace(0.0, n * OUTPUT_DT, n + 1)
    runs, ys = {}, {}

    for dt, label in ((1e-4, "1e-4"), (1e-5, "1e-5"), (5e-4, "5e-4"), (1e-3, "1e-3")):
        key = f"ehopt_rk4_dt{label}"
        _log(f"pid: {key}")
        runs[key], res = _ehopt_case("pid", dt, plant, gains, scenario, duration, repeats["ehopt"])
        # a failed run (shorter arrays) is recorded with its status and NaN accuracy instead
        if res.ok and (res.t.shape != t_eval.shape or np.max(np.abs(res.t - t_eval)) > 1e-9):
            raise RuntimeError(f"{key}: output grid differs from the 1 kHz grid")
        ys[key] = res["y"]

    sim = Simulator("pid", dt=1e-4)  # from the cache by now; gives rhs, pack and x0
    p = sim.loop.pack(plant, gains, scenario)
    x0 = sim.loop.initial_state(plant, gains, scenario)
    f_np = numpy_pid_rhs(plant, gains, scenario)

    _log("pid: reference (LSODA rtol 1e-12) and its check (DOP853 rtol 1e-12)")
    ref_atol = PID_ATOL * REFERENCE_ATOL_FACTOR
    ref_row, ref = _ivp_case(f_np, x0, t_eval, 1, method="LSODA", rtol=REFERENCE_RTOL,
                             atol=ref_atol)
    chk_row, chk = _ivp_case(f_np, x0, t_eval, 1, method="DOP853", rtol=REFERENCE_RTOL,
                             atol=ref_atol)
    y_ref = ref.y[0]
    chk_row.update(_max_dy(chk.y[0], y_ref, t_eval))

    _log("pid: solve_ivp LSODA, numpy RHS")
    runs["solve_ivp_lsoda_numpy"], sol = _ivp_case(f_np, x0, t_eval, repeats["scipy"],
                                                   method="LSODA", rtol=RTOL, atol=PID_ATOL)
    ys["solve_ivp_lsoda_numpy"] = sol.y[0]

    _log("pid: solve_ivp LSODA, CasADi RHS called from Python")
    runs["solve_ivp_lsoda_casadi"], sol = _ivp_case(casadi_rhs(sim, p), x0, t_eval,
                                                    repeats["scipy"], method="LSODA", rtol=RTOL,
                                                    atol=PID_ATOL)
    ys["solve_ivp_lsoda_casadi"] = sol.y[0]

    _log("pid: python-control input_output_response, LSODA, numpy RHS")
    system = control.nlsys(lambda t, x, u, params: f_np(t, x), None, inputs=0,
                           states=["y", "v", "p1", "p2", "integral_error"], name="ehsa_pid")
    best, walls, resp = _best_of(
        lambda: control.input_output_response(
            system, t_eval, 0.0, x0, solve_ivp_method="LSODA",
            solve_ivp_kwargs={"rtol": RTOL, "atol": PID_ATOL}), repeats["control"])
    runs["python_control_lsoda_numpy"] = {"method": "LSODA", "rtol": RTOL,
                                          "atol": PID_ATOL.tolist(), "wall_s": best,
                                          "wall_s_all": walls}
    ys["python_control_lsoda_numpy"] = np.asarray(resp.states)[0]

    for key, y in ys.items():
        runs[key].update(_max_dy(y, y_ref, t_eval))

    ratios = {}
    ehopt_keys = ("ehopt_rk4_dt1e-4", "ehopt_rk4_dt1e-5", "ehopt_rk4_dt5e-4", "ehopt_rk4_dt1e-3")
    for other in ("solve_ivp_lsoda_numpy", "solve_ivp_lsoda_casadi", "python_control_lsoda_numpy"):
        for key in ehopt_keys:
            ratios[f"{other}/{key}"] = _ratio(runs[other]["wall_s"], runs[key]["wall_s"])
    # the target: ehopt vs solve_ivp when both are within 1 micrometre of the reference;
    # ehopt's representative is its fastest step that meets that accuracy
    accurate = [k for k in ehopt_keys if runs[k].get("max_abs_dy_um", np.inf) <= ACCURACY_UM]
    fastest = min(accurate, key=lambda k: runs[k]["wall_s"]) if accurate else None
    matching = {"accuracy_um": ACCURACY_UM, "ehopt_run": fastest,
                "solve_ivp_within_accuracy":
                    bool(runs["solve_ivp_lsoda_numpy"]["max_abs_dy_um"] <= ACCURACY_UM),
                "solve_ivp_over_ehopt": (_ratio(runs["solve_ivp_lsoda_numpy"]["wall_s"],
                                                runs[fastest]["wall_s"]) if fastest else None)}

    # Pointwise check of the two models along the reference trajectory: relative to each
    # derivative's largest magnitude, since p1' and y' differ by 10^10 in scale.
    X = ref.y
    f_ca = np.asarray(sim.loop.rhs.map(X.shape[1])(X, t_eval[None, :], p))
    f_nu = np.column_stack([f_np(t, X[:, k]) for k, t in enumerate(t_eval)])
    scale = np.max(np.abs(f_ca), axis=1)
    rel = np.max(np.abs(f_nu - f_ca), axis=1) / np.where(scale > 0, scale, 1.0)
    model_check = {
        "numpy_vs_ehopt_max_abs_dy_um": _max_dy(ys["solve_ivp_lsoda_numpy"],
                                                ys["ehopt_rk4_dt1e-4"], t_eval)["max_abs_dy_um"],
        "reference_vs_ehopt_dt1e-5_max_abs_dy_um": runs["ehopt_rk4_dt1e-5"]["max_abs_dy_um"],
        "numpy_vs_casadi_rhs_in_lsoda_max_abs_dy_um": _max_dy(
            ys["solve_ivp_lsoda_numpy"], ys["solve_ivp_lsoda_casadi"], t_eval)["max_abs_dy_um"],
        "rhs_max_rel_diff": dict(zip(sim.loop.state_names, rel.tolist(), strict=True)),
        "rhs_points": int(X.shape[1]),
    }
    return {
        "controller": "pid", "gains": gains.to_dict(), "plant": "PlantParams() defaults",
        "scenario": SCENARIO, "duration_s": float(t_eval[-1]), "samples": int(t_eval.size),
        "reference": {**ref_row, "model": "numpy_pid_rhs", "check": chk_row},
        "runs": runs, "ratios": ratios, "matching_accuracy": matching,
        "model_check": model_check,
    }


# -- the C limit (issue 17 point 2) ---------------------------------------------------------------
HAND_C = Path(__file__).resolve().parent / "hand_pid.c"
HAND_C_FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fPIC", "-shared")
"""The flags of ehopt's batched kernel without its vectorisation pragmas: the limit is the fastest
plain C this compiler makes of the loop."""
C_LIMIT_TARGETS = {"1e-3": 2.0, "1e-4": 1.3}
"""Issue 17 point 2: Simulator.run within 2x of the hand-written C at dt = 1e-3, 1.3x at 1e-4."""


def hand_c_parameters(plant: PlantParams, gains: PIDGains, scenario) -> np.ndarray:
    """The parameter array of ``hand_pid_rk4`` (its enum order), from the same records."""
    ku = (math.sqrt(2.0) * plant.discharge_coefficient * plant.area_gradient
          / math.sqrt(plant.density) * plant.spool_gain)
    return np.array([
        plant.area, plant.volume_1, plant.volume_2, plant.mass, plant.viscous_damping,
        plant.bulk_modulus, plant.leakage, ku, plant.supply_pressure, plant.return_pressure,
        plant.friction_amplitude, plant.friction_velocity, plant.input_limit,
        plant.orifice_transition**2, scenario.amplitude, 2 * math.pi * scenario.frequency,
        scenario.softstart_rate, scenario.load_step, scenario.load_step_start,
        scenario.load_step_rate, scenario.load_sine, 2 * math.pi * scenario.load_sine_frequency,
        scenario.load_sine_start, scenario.load_sign, gains.kp, gains.ki, gains.kd,
    ], dtype=float)


def load_hand_c(folder: Path) -> tuple[Callable, float, str]:
    """Compile ``hand_pid.c`` with the system compiler; (runner, compile seconds, command)."""
    import ctypes
    import shlex

    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler: the C limit cannot be measured")
    lib = folder / "hand_pid.so"
    argv = [*shlex.split(cc), *HAND_C_FLAGS, str(HAND_C), "-o", str(lib), "-lm"]
    start = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True, text=True)
    compile_s = time.perf_counter() - start
    ptr = ctypes.POINTER(ctypes.c_double)
    fn = ctypes.CDLL(str(lib)).hand_pid_rk4
    fn.restype = ctypes.c_int
    fn.argtypes = [ptr, ctypes.c_double, ctypes.c_long, ctypes.c_long, ptr, ptr]

    def run(q: np.ndarray, x0: np.ndarray, dt: float, n_out: int, n_sub: int) -> np.ndarray:
        """States and outputs at the 1 kHz samples after t = 0, shape (n_out, 11)."""
        x = np.array(x0, dtype=float)
        Y = np.empty((n_out, 11))
        fn(q.ctypes.data_as(ptr), dt, n_out, n_sub, x.ctypes.data_as(ptr), Y.ctypes.data_as(ptr))
        return Y

    return run, compile_s, " ".join(shlex.quote(a) for a in argv[:-4] + ["hand_pid.c"])


def bench_c_limit(duration: float, repeats: int, folder: Path) -> dict:
    """ehopt's ``Simulator.run`` against the hand-written C RK4 of the PID loop, same run.

    Both record the same 11 values per 1 kHz sample; the two are timed alternately (best of
    ``repeats`` each, wall and CPU time: on a shared machine the CPU time is the steadier) so
    that both see the same machine load, and their trajectories are compared (max |dy|, and the
    largest difference of any recorded value relative to its scale).
    """
    plant, scenario, gains = PlantParams(), load_scenario(SCENARIO), PID_GAINS
    run_c, compile_s, command = load_hand_c(folder)
    q = hand_c_parameters(plant, gains, scenario)
    n_out = round(duration / OUTPUT_DT)
    out: dict = {"compile_s": compile_s, "compiler": command, "duration_s": n_out * OUTPUT_DT,
                 "targets": C_LIMIT_TARGETS, "runs": {}}
    for label, dt in (("1e-3", 1e-3), ("1e-4", 1e-4)):
        _log(f"c limit: dt {label}")
        out["runs"][label] = _c_limit_case(label, dt, run_c, q, duration, n_out, repeats)
    return out


def _c_limit_case(label: str, dt: float, run_c: Callable, q: np.ndarray, duration: float,
                  n_out: int, repeats: int) -> dict:
    """One step of :func:`bench_c_limit`: the hand C, ehopt now and before, and their parts."""
    plant, scenario, gains = PlantParams(), load_scenario(SCENARIO), PID_GAINS
    sim = Simulator("pid", dt=dt, method="rk4")
    before = Simulator("pid", dt=dt, method="rk4", backend="casadi")  # the path until 17.2
    x0 = sim.loop.initial_state(plant, gains, scenario)
    n_sub = sim.n_sub
    p = sim.loop.pack(plant, gains, scenario)
    res = sim.run(plant, gains, scenario, duration=duration)  # warm: loaded, first call done
    before.run(plant, gains, scenario, duration=duration)
    Yc = run_c(q, x0, dt, n_out, n_sub)
    cases = {
        "c": lambda: run_c(q, x0, dt, n_out, n_sub),
        "ehopt": lambda: sim.run(plant, gains, scenario, duration=duration),
        "ehopt_casadi_chunk": lambda: before.run(plant, gains, scenario, duration=duration),
        # where the time goes: the compiled code alone, called as the run calls it
        "kernel_calls_only": lambda: _kernel_calls(sim, x0, p, n_out),
        "casadi_chunk_calls_only": lambda: _chunk_calls(before, x0, p, n_out, False),
        "casadi_chunk_calls_and_to_numpy": lambda: _chunk_calls(before, x0, p, n_out, True),
    }
    wall = {k: [] for k in cases}
    cpu = {k: [] for k in cases}
    for _ in range(max(1, repeats)):
        for key, fn in cases.items():
            start, c0 = time.perf_counter(), time.process_time()
            got = fn()
            wall[key].append(time.perf_counter() - start)
            cpu[key].append(time.process_time() - c0)
            if key == "ehopt":
                res = got
    Ye = np.hstack([res.states, res.outputs])[1:]
    names = sim.loop.state_names + sim.loop.output_names
    scale = np.max(np.abs(Ye), axis=0)
    rel = np.max(np.abs(Yc - Ye), axis=0) / np.where(scale > 0, scale, 1.0)
    best = {k: min(v) for k, v in wall.items()}
    best_cpu = {k: min(v) for k, v in cpu.items()}
    return {
        "dt": dt, "steps": n_out * n_sub, "status": res.status, "backend": sim.backend,
        "backend_detail": sim.backend_detail,
        "c_wall_s": best["c"], "c_wall_s_all": wall["c"],
        "ehopt_wall_s": best["ehopt"], "ehopt_wall_s_all": wall["ehopt"],
        "c_cpu_s": best_cpu["c"], "ehopt_cpu_s": best_cpu["ehopt"],
        "ehopt_over_c": _ratio(best["ehopt"], best["c"]),
        "ehopt_over_c_cpu": _ratio(best_cpu["ehopt"], best_cpu["c"]),
        "within_target": _ratio(best["ehopt"], best["c"]) <= C_LIMIT_TARGETS[label],
        "best_wall_s": best, "best_cpu_s": best_cpu,
        "casadi_chunk_over_c": _ratio(best["ehopt_casadi_chunk"], best["c"]),
        "max_abs_dy_um": float(np.max(np.abs(Yc[:, 0] - Ye[:, 0])) * UM),
        "max_rel_diff": float(np.max(rel)),
        "max_rel_diff_by_column": dict(zip(names, rel.tolist(), strict=True)),
    }


def _kernel_calls(sim: Simulator, x0: np.ndarray, p: np.ndarray, n_out: int) -> None:
    """The one-lane kernel's calls of a run, nothing else (``Simulator.run``'s schedule)."""
    from ehopt.sim.kernel import aligned_empty

    X, P = aligned_empty((x0.size, 1)), aligned_empty((p.size, 1))
    X[:, 0], P[:, 0] = x0, p
    Y = np.empty((n_out, sim._kernel.ny, 1))  # noqa: SLF001 - the engine's own kernel, timed
    T, first = sim._kernel_times(n_out), 0  # noqa: SLF001
    for keep in sim._chunk_sizes(n_out):  # noqa: SLF001
        sim._kernel.run(X, P, T[first:first + keep], sim.dt, sim.n_sub,  # noqa: SLF001
                        Y=Y[first:first + keep], restart=sim.chunk)
        first += keep


def _chunk_calls(sim: Simulator, x0: np.ndarray, p: np.ndarray, n_out: int,
                 to_numpy: bool) -> None:
    """The compiled CasADi chunk's calls of a run (and their conversion to NumPy arrays)."""
    chunk = sim._run_chunk  # noqa: SLF001 - the CasADi path, timed
    x = x0
    for k in range(-(-n_out // sim.chunk)):
        T = k * sim.chunk * sim.output_dt + sim.output_dt * np.arange(sim.chunk)
        X, Y = chunk(x, T[None, :], sim.dt, p)
        x = X[:, -1]
        if to_numpy:
            np.asarray(X), np.asarray(Y)


def bench_rig_single(duration: float, repeats: int) -> dict:
    """Why the rig's single runs stay on the CasADi sampled chunk: one run through it against one
    run through the rig's batched kernel (8 lanes, its narrowest), rig preset, CPU time."""
    from ehopt.rig import load_params
    from ehopt.sim import BatchSimulator

    rig = load_params("rig").rig
    plant, scenario = PlantParams(), load_scenario(SCENARIO)
    out = {"duration_s": duration, "rig": "preset 'rig'"}
    for name in ("pid", "rbfsmeso-corrected"):
        _log(f"rig single run: {name}")
        ctrl = get_controller(name)
        gains, dt = ctrl.default_gains(), ctrl.recommended_dt
        single = Simulator(name, dt=dt, rig=rig)
        batch = BatchSimulator(name, dt=dt, batch=1, rig=rig)
        cases = {"sampled_chunk": lambda s=single, g=gains: s.run(plant, g, scenario,
                                                                    duration=duration),
                 "rig_kernel_one_run": lambda b=batch, g=gains: b.run([plant], g, scenario,
                                                                      duration=duration)}
        for fn in cases.values():
            fn()
        cpu = {k: [] for k in cases}
        for _ in range(max(1, repeats)):
            for key, fn in cases.items():
                c0 = time.process_time()
                fn()
                cpu[key].append(time.process_time() - c0)
        best = {k: min(v) for k, v in cpu.items()}
        out[name] = {"dt": dt, "cpu_s": best,
                     "kernel_over_chunk": _ratio(best["rig_kernel_one_run"],
                                                 best["sampled_chunk"])}
    return out


# -- rbfsmeso-corrected loop ---------------------------------------------------------------------
def rbf_atol(state_names: tuple[str, ...]) -> np.ndarray:
    """Absolute tolerances of the 61 rbfsmeso-corrected states, by name.

    Plant states as :data:`PID_ATOL`; ESO estimates like the states they estimate (x1_hat 1e-10 m,
    x2_hat 1e-9 m/s) and d1_hat 1e-8 m/s^2 (peak ~75 m/s^2). RBF weights 1e-6: about 1e-9 of their
    20-s peak (~500) and, since they enter f2_hat (~3e7 N/s) and g_hat (~1e7 N/(s V)) through
    basis values <= 1, some 1e-13 of those terms. Tolerances set from the weights' early values
    (~1e-5) instead would make LSODA crawl (millions of evaluations per simulated second) with
    no effect on y.
    """
    fixed = {"y": 1e-10, "v": 1e-9, "p1": 1e-2, "p2": 1e-2, "x1_hat": 1e-10, "x2_hat": 1e-9,
             "d1_hat": 1e-8}
    return np.array([fixed.get(name, 1e-6 if name.startswith("w_") else 1e-8)
                     for name in state_names])


def bench_rbf(duration: float, repeats: dict) -> dict:
    """ehopt vs solve_ivp LSODA (CasADi RHS from Python, with and without exact Jacobian).

    Parameters
    ----------
    duration : float
        Simulated time [s].
    repeats : dict
        Repeats per family (``ehopt``, ``ehopt_slow``, ``scipy_slow``).

    Returns
    -------
    dict
        The ``rbfsmeso_corrected`` block of the JSON.
    """
    name = "rbfsmeso-corrected"
    plant, scenario = PlantParams(), load_scenario(SCENARIO)
    n = round(duration / OUTPUT_DT)
    t_eval = np.linspace(0.0, n * OUTPUT_DT, n + 1)
    runs, ys = {}, {}
    gains = get_controller(name).default_gains()
    for dt, label, reps in ((1e-4, "1e-4", repeats["ehopt"]),
                            (1e-5, "1e-5", repeats["ehopt_slow"])):
        key = f"ehopt_rk4_dt{label}"
        _log(f"{name}: {key}")
        runs[key], res = _ehopt_case(name, dt, plant, gains, scenario, duration, reps)
        ys[key] = res["y"]
    sim = Simulator(name, dt=1e-4)  # from the cache by now
    p = sim.loop.pack(plant, gains, scenario)
    x0 = sim.loop.initial_state(plant, gains, scenario)
    atol = rbf_atol(sim.loop.state_names)
    f_ca = casadi_rhs(sim, p)

    _log(f"{name}: solve_ivp LSODA, CasADi RHS")
    runs["solve_ivp_lsoda_casadi"], sol = _ivp_case(f_ca, x0, t_eval, repeats["scipy_slow"],
                                                    method="LSODA", rtol=RTOL, atol=atol)
    ys["solve_ivp_lsoda_casadi"] = sol.y[0]
    _log(f"{name}: solve_ivp LSODA, CasADi RHS and exact Jacobian")
    runs["solve_ivp_lsoda_casadi_jac"], sol = _ivp_case(
        f_ca, x0, t_eval, repeats["scipy_slow"], method="LSODA", rtol=RTOL, atol=atol,
        jac=casadi_jacobian(sim, p))
    ys["solve_ivp_lsoda_casadi_jac"] = sol.y[0]

    basis = ys["solve_ivp_lsoda_casadi"]
    for key, y in ys.items():
        if key != "solve_ivp_lsoda_casadi":
            runs[key].update(_max_dy(y, basis, t_eval))
    pairs = {
        "ehopt_dt1e-4_vs_ehopt_dt1e-5": _max_dy(ys["ehopt_rk4_dt1e-4"], ys["ehopt_rk4_dt1e-5"],
                                                t_eval),
        "lsoda_vs_ehopt_dt1e-5": _max_dy(basis, ys["ehopt_rk4_dt1e-5"], t_eval),
        "lsoda_jac_vs_ehopt_dt1e-5": _max_dy(ys["solve_ivp_lsoda_casadi_jac"],
                                             ys["ehopt_rk4_dt1e-5"], t_eval),
    }
    ratios = {}
    for other in ("solve_ivp_lsoda_casadi", "solve_ivp_lsoda_casadi_jac"):
        for key in ("ehopt_rk4_dt1e-4", "ehopt_rk4_dt1e-5"):
            ratios[f"{other}/{key}"] = _ratio(runs[other]["wall_s"], runs[key]["wall_s"])
    return {
        "controller": name, "gains": gains.to_dict(), "states": sim.loop.n_states,
        "scenario": SCENARIO, "duration_s": float(t_eval[-1]), "samples": int(t_eval.size),
        "accuracy_basis": "solve_ivp_lsoda_casadi", "runs": runs, "pairs": pairs,
        "ratios": ratios,
    }


# -- memory --------------------------------------------------------------------------------------
# Both snippets print ru_maxrss and, where Linux provides it, VmHWM (the high-water mark of the
# process image itself) as a cross-check.
_MEMORY_PROBE = """
import json, resource
try:
    hwm = int(next(line.split()[1] for line in open("/proc/self/status")
                   if line.startswith("VmHWM:")))
except (OSError, StopIteration):
    hwm = None
"""

_MEMORY_BASELINE = """
import casadi, ehopt
""" + _MEMORY_PROBE + """
print(json.dumps({"ru_maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "vm_hwm_kib": hwm}))
"""

_MEMORY_RUN = """
from ehopt import PlantParams, Simulator, load_scenario
from ehopt.controllers import PIDGains
sim = Simulator("pid", dt=1e-5, method="rk4")
res = sim.run(PlantParams(), PIDGains(kp=1500.0, ki=10.0, kd=0.0), load_scenario("high-speed"),
              duration=DURATION)
""" + _MEMORY_PROBE + """
print(json.dumps({"ru_maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "vm_hwm_kib": hwm, "status": res.status, "steps": res.info["steps"],
                  "samples": len(res.t), "compile_s": sim.compile_s}))
"""

# Linux keeps ru_maxrss across fork/vfork + exec: a child started straight from this process
# (a few hundred MB by now) would report this process's peak, not its own. A tiny launcher in
# between starts the measured process from a ~10 MB parent, so its ru_maxrss is its own.
_LAUNCHER = ("import subprocess, sys; "
             "sys.exit(subprocess.run([sys.executable, '-c', sys.argv[1]]).returncode)")


def _rss(code: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, code], capture_output=True,
                          text=True, check=True, timeout=900)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    # ru_maxrss is KiB on Linux but bytes on macOS
    kib = out["ru_maxrss_kib"] / (1024 if sys.platform == "darwin" else 1)
    out.update(ru_maxrss_kib=kib, peak_rss_mib=kib / 1024, peak_rss_mb=kib * 1024 / 1e6)
    return out


def bench_memory(duration: float) -> dict:
    """Peak RSS of a fresh process: imports only, and the PID loop at dt = 1e-5.

    Parameters
    ----------
    duration : float
        Simulated time of the PID run [s] (20 s: 2 million steps, 20001 samples).
    """
    _log("memory: fresh subprocesses")
    base = _rss(_MEMORY_BASELINE)
    run = _rss(_MEMORY_RUN.replace("DURATION", repr(float(duration))))
    return {"method": "resource.getrusage(RUSAGE_SELF).ru_maxrss of a fresh python started "
                      "through a tiny launcher", "unit_mb": "1e6 bytes",
            "import_only": base, "pid_dt1e-5": {**run, "duration_s": duration},
            "increase_mb": run["peak_rss_mb"] - base["peak_rss_mb"]}


# -- report --------------------------------------------------------------------------------------
def machine_info() -> dict:
    """Platform, CPU and library versions."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cc = compiler()
    cc_version = None
    if cc:
        try:
            out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
            cc_version = out.stdout.splitlines()[0] if out.stdout else None
        except (OSError, subprocess.SubprocessError):
            pass
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
        "casadi": ca.__version__, "control": control.__version__, "ehopt": ehopt.__version__,
        "c_compiler": cc_version,
    }


def _fmt(x: float, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    if 1e-2 <= abs(x) < 1e4:
        return f"{x:.{digits + 1}g}"
    return f"{x:.{digits}e}".replace("e-0", "e-").replace("e+0", "e")


def render_markdown(data: dict) -> str:
    """A README-sized summary of the JSON."""
    pid, rbf, mem, mach = data["pid"], data["rbfsmeso_corrected"], data["memory"], data["machine"]
    R = pid["runs"]
    base = R["ehopt_rk4_dt1e-4"]["wall_s"]
    rows = [
        ("ehopt RK4, compiled", "dt = 1e-4", "ehopt_rk4_dt1e-4"),
        ("ehopt RK4, compiled", "dt = 1e-5", "ehopt_rk4_dt1e-5"),
        ("ehopt RK4, compiled", "dt = 5e-4", "ehopt_rk4_dt5e-4"),
        ("ehopt RK4, compiled", "dt = 1e-3", "ehopt_rk4_dt1e-3"),
        ("scipy solve_ivp LSODA, numpy RHS", "rtol = 1e-8", "solve_ivp_lsoda_numpy"),
        ("scipy solve_ivp LSODA, CasADi RHS from Python", "rtol = 1e-8",
         "solve_ivp_lsoda_casadi"),
        ("python-control input_output_response, LSODA", "rtol = 1e-8",
         "python_control_lsoda_numpy"),
    ]
    lines = [
        f"**PID** (kp = 1500, ki = 10, kd = 0), {pid['scenario']} scenario, "
        f"{pid['duration_s']:g} s, outputs at 1 kHz ({data['mode']} run, {data['date'][:10]})",
        "",
        "| Simulator | Step / tolerance | Run time [s] | Time / ehopt dt 1e-4 | "
        "max abs dy vs reference [um] |",
        "|---|---|---:|---:|---:|",
    ]
    for label, step, key in rows:
        r = R[key]
        lines.append(f"| {label} | {step} | {_fmt(r['wall_s'])} | "
                     f"{_fmt(_ratio(r['wall_s'], base))}x | {_fmt(r['max_abs_dy_um'])} |")
    ref = pid["reference"]
    comp = "; ".join(f"dt {label}: {_fmt(R[k]['compile_s'])} s (setup "
                     f"{_fmt(R[k]['setup_s'])} s, from cache {_fmt(R[k]['setup_cached_s'])} s)"
                     for label, k in (("1e-4", "ehopt_rk4_dt1e-4"), ("1e-5", "ehopt_rk4_dt1e-5")))
    mc = pid["model_check"]
    lines += [
        "",
        f"Reference: solve_ivp LSODA rtol 1e-12 on the numpy model ({_fmt(ref['wall_s'])} s); "
        f"DOP853 rtol 1e-12 agrees within {_fmt(ref['check']['max_abs_dy_um'])} um. "
        f"The independent numpy model and ehopt's CasADi model agree within "
        f"{_fmt(mc['reference_vs_ehopt_dt1e-5_max_abs_dy_um'])} um (reference vs ehopt dt 1e-5). "
        f"At matching accuracy (both within {pid['matching_accuracy']['accuracy_um']:g} um of "
        f"the reference; ehopt's fastest such step is {pid['matching_accuracy']['ehopt_run']}) "
        f"solve_ivp LSODA takes {_fmt(pid['matching_accuracy']['solve_ivp_over_ehopt'])}x as "
        f"long as ehopt (target: 20x). "
        f"Compile time with an empty cache, not in the ratios: {comp}.",
        "",
    ]
    Q = rbf["runs"]
    rb = Q["ehopt_rk4_dt1e-4"]["wall_s"]
    lines += [
        f"**rbfsmeso-corrected** ({rbf['states']} states), {rbf['scenario']} scenario, "
        f"{rbf['duration_s']:g} s",
        "",
        "| Simulator | Step / tolerance | Run time [s] | Time / ehopt dt 1e-4 | "
        "max abs dy vs LSODA [um] |",
        "|---|---|---:|---:|---:|",
    ]
    for label, step, key in (
        ("ehopt RK4, compiled", "dt = 1e-4", "ehopt_rk4_dt1e-4"),
        ("ehopt RK4, compiled", "dt = 1e-5", "ehopt_rk4_dt1e-5"),
        ("scipy solve_ivp LSODA, CasADi RHS from Python", "rtol = 1e-8",
         "solve_ivp_lsoda_casadi"),
        ("same, with exact CasADi Jacobian", "rtol = 1e-8", "solve_ivp_lsoda_casadi_jac"),
    ):
        q = Q[key]
        dy = "(basis)" if key == rbf["accuracy_basis"] else _fmt(q["max_abs_dy_um"])
        lines.append(f"| {label} | {step} | {_fmt(q['wall_s'])} | "
                     f"{_fmt(_ratio(q['wall_s'], rb))}x | {dy} |")
    lim = data["c_limit"]
    lines += [
        "",
        f"**The C limit** (issue 17 point 2): the PID loop by hand in C (`benchmarks/hand_pid.c`, "
        f"RK4, the same 11 values recorded at 1 kHz, `{lim['compiler']}`), against ehopt's "
        f"`Simulator.run`, {lim['duration_s']:g} s, timed alternately in this run",
        "",
        "| dt | hand C [s] | ehopt [s] | ehopt / C (wall) | ehopt / C (CPU) | target | "
        "max rel. diff |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, r in lim["runs"].items():
        lines.append(f"| {label} | {_fmt(r['c_wall_s'])} | {_fmt(r['ehopt_wall_s'])} | "
                     f"{_fmt(r['ehopt_over_c'])}x | {_fmt(r['ehopt_over_c_cpu'])}x | "
                     f"{lim['targets'][label]:g}x | {_fmt(r['max_rel_diff'])} |")
    if data.get("rig_single"):
        rs = data["rig_single"]
        lines += ["", "Rig single runs (rig preset, 5 s, CPU): one run through the rig kernel "
                  "(8 lanes) over the CasADi sampled chunk: " + ", ".join(
                      f"{k} {_fmt(rs[k]['kernel_over_chunk'])}x"
                      for k in ("pid", "rbfsmeso-corrected")) + "."]
    lines += ["", "Where the time goes (best CPU time [s] of each part, same run):", "",
              "| dt | hand C | ehopt run | its kernel calls | before: CasADi chunk run | "
              "its calls | calls + to NumPy |", "|---|---:|---:|---:|---:|---:|---:|"]
    for label, r in lim["runs"].items():
        b = r["best_cpu_s"]
        lines.append(f"| {label} | {_fmt(b['c'])} | {_fmt(b['ehopt'])} | "
                     f"{_fmt(b['kernel_calls_only'])} | {_fmt(b['ehopt_casadi_chunk'])} | "
                     f"{_fmt(b['casadi_chunk_calls_only'])} | "
                     f"{_fmt(b['casadi_chunk_calls_and_to_numpy'])} |")
    lines += [
        "",
        f"ehopt at dt 1e-4 and 1e-5 agree within "
        f"{_fmt(rbf['pairs']['ehopt_dt1e-4_vs_ehopt_dt1e-5']['max_abs_dy_um'])} um, so this column "
        "is mostly LSODA's own error at rtol 1e-8.",
        "",
        f"Peak memory (ru_maxrss) of a fresh process running the PID loop at dt = 1e-5 for "
        f"{mem['pid_dt1e-5']['duration_s']:g} s ({mem['pid_dt1e-5']['steps']:,} steps): "
        f"{_fmt(mem['pid_dt1e-5']['peak_rss_mb'], 3)} MB; importing ehopt and casadi only: "
        f"{_fmt(mem['import_only']['peak_rss_mb'], 3)} MB.",
        "",
        f"Machine: {mach['cpu']} ({mach['cpu_count']} CPUs), {mach['platform']}, Python "
        f"{mach['python']}, numpy {mach['numpy']}, scipy {mach['scipy']}, casadi "
        f"{mach['casadi']}, python-control {mach['control']}. Run times are the best of "
        f"{data['repeats']['ehopt']} (ehopt) / {data['repeats']['scipy']} (scipy, python-control) "
        "runs.",
    ]
    return "\n".join(lines) + "\n"


def _clean(obj):
    """JSON-safe copy: NaN and infinities become null (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="folder for the JSON and Markdown")
    parser.add_argument("--short", action="store_true",
                        help="quick mode for tests: 1 s PID, 1 s rbfsmeso-corrected, fewer "
                             "repeats, the configured compile cache")
    args = parser.parse_args(argv)

    if args.short:
        durations = {"pid": 1.0, "rbf": 1.0}
        repeats = {"ehopt": 3, "ehopt_slow": 1, "scipy": 1, "control": 1, "scipy_slow": 1,
                   "c_limit": 1}
    else:
        durations = {"pid": 20.0, "rbf": 20.0}
        repeats = {"ehopt": 5, "ehopt_slow": 2, "scipy": 3, "control": 3, "scipy_slow": 2,
                   "c_limit": 15}

    # An empty compile cache, so compile_s is a first-use figure; cache_dir() reads the variable
    # on every call and the subprocesses of the memory measurement inherit it (warm by then).
    # --short (the tests' mode, whose timings nobody reads) keeps the configured cache instead:
    # the test session has compiled the same loops already, and compile_s is then 0.
    cache = tempfile.mkdtemp(prefix="ehopt-bench-cache-")
    if not args.short:
        os.environ["EHOPT_CACHE_DIR"] = cache
    started = time.perf_counter()
    try:
        data = {
            "benchmark": "simulation",
            "issue": "fast simulator, point 8",
            "date": datetime.now(UTC).isoformat(timespec="seconds"),
            "mode": "short" if args.short else "full",
            "compile_cache": "configured" if args.short else "empty",
            "machine": machine_info(),
            "repeats": repeats,
            "output_dt_s": OUTPUT_DT,
        }
        data["pid"] = bench_pid(durations["pid"], repeats)
        data["rbfsmeso_corrected"] = bench_rbf(durations["rbf"], repeats)
        data["memory"] = bench_memory(durations["pid"])
        data["c_limit"] = bench_c_limit(durations["pid"], repeats["c_limit"], Path(cache))
        # full mode only: compiling the 61-state rig loop twice would double the short run
        data["rig_single"] = None if args.short else bench_rig_single(5.0, 3)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    pid = data["pid"]
    data["targets"] = {
        "ehopt_dt1e-4_within_1um": pid["runs"]["ehopt_rk4_dt1e-4"]["max_abs_dy_um"] < 1.0,
        "ehopt_dt1e-4_20x_faster_than_solve_ivp":
            pid["ratios"]["solve_ivp_lsoda_numpy/ehopt_rk4_dt1e-4"] >= 20.0,
        "ehopt_dt5e-4_20x_faster_than_solve_ivp":
            pid["ratios"]["solve_ivp_lsoda_numpy/ehopt_rk4_dt5e-4"] >= 20.0,
        "peak_rss_dt1e-5_under_200MB": data["memory"]["pid_dt1e-5"]["peak_rss_mb"] < 200.0,
        **{f"ehopt_within_{C_LIMIT_TARGETS[k]:g}x_of_c_dt{k}": r["within_target"]
           for k, r in data["c_limit"]["runs"].items()},
    }
    data["benchmark_wall_s"] = time.perf_counter() - started

    data = _clean(data)
    markdown = render_markdown(data)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "simulation_benchmark.json", json.dumps(data, indent=2) + "\n")
    atomic_write_text(args.out / "simulation_benchmark.md", markdown)
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
