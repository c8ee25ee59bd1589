"""Calibrate the parameters the paper leaves out so that its PID reproduces its figures.

The paper's PID (kp = 1500, ki = 10, kd = 0) reaches a maximum tracking error of 0.42 mm at low
speed and 2.8 mm at high speed. Table 1 fixes A, V0, m, B and rho; this study fixes the other
assumptions at literature values (bulk modulus, supply and return pressure, friction, spool gain,
discharge coefficient) and fits the two quantities that decide the PID's errors:

* the valve's area gradient ``w`` (sets the velocity gain Kv = kp k_u sqrt(dp) / A, hence the
  lag error while tracking), and
* the cross-port leakage ``Ct`` (sets the error under load, and the damping of the oil column).

A proportional position loop on a valve-controlled cylinder limit-cycles unless the hydraulic
damping exceeds the velocity gain: ``2 zeta omega_h ~ 4 Ct beta / (V01 + V02) > Kv`` (the valve's
flow-pressure coefficient vanishes at null, and B = 95 N s/m adds only B/m = 0.05 1/s). The fit is
therefore constrained to ``4 Ct beta / Vt >= margin * Kv0`` and the result is checked by the frozen
-time eigenvalues of the closed loop along both simulated runs.

The fit is a CasADi NLP solved by IPOPT: the decision variables are log(w) and log(Ct), the
objective is the sum of squared log-ratios of simulated to published maximum errors (evaluated by
the compiled simulator through a ``casadi.Callback`` with finite-difference derivatives), and the
stability constraint is symbolic.

Usage::

    python studies/calibrate_pid.py --out results/calibration [--short]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import casadi as ca
import numpy as np

from ehopt import PlantParams, Simulator, load_scenario
from ehopt.analysis import frozen_spectrum
from ehopt.plotting import save_figure
from ehopt.records import atomic_write_text

PAPER_PID_MAX_ERROR = {"low-speed": 0.42e-3, "high-speed": 2.8e-3}
"""Maximum PID tracking errors read from the paper's text (section 3) [m]."""

FIT_TOLERANCE = 1.2
"""Accepted ratio of simulated to published maximum error (either way) in the fit."""

STABILITY_MARGIN = 1.25
"""Required ratio of leakage damping 4 Ct beta / Vt to the velocity gain Kv at no load."""

MODE_DECAY = 10.0
"""Required decay rate of the hydraulic mode at every sample of both runs: Re(lambda) <= -10 1/s."""


def velocity_gain(P: PlantParams, kp: float) -> float:
    """No-load velocity gain Kv = kp k_u sqrt((p_s - p_r)/2) / A [1/s]."""
    return kp * P.ku * math.sqrt(0.5 * (P.supply_pressure - P.return_pressure)) / P.area


def leakage_damping(P: PlantParams) -> float:
    """Damping bandwidth 4 Ct beta / (V01 + V02) provided by the leakage [1/s]."""
    return 4 * P.leakage * P.bulk_modulus / (P.volume_1 + P.volume_2)


class MaxErrors:
    """Simulated PID maximum errors of both scenarios as a function of (log w, log Ct)."""

    def __init__(self, base: PlantParams, dt: float, every: int = 4):
        self.base = base
        self.every = every  # frozen-time spectra at every ``every``-th sample
        self.sim = Simulator("pid", dt=dt)
        self.gains = self.sim.loop.controller.default_gains()
        self.scenarios = {name: load_scenario(name) for name in PAPER_PID_MAX_ERROR}
        self.evaluations = 0

    def plant(self, z) -> PlantParams:
        return self.base.replace(area_gradient=float(math.exp(z[0])), leakage=float(math.exp(z[1])))

    def evaluate(self, z) -> dict:
        """Maximum error [m] and worst real part of the hydraulic mode [1/s] per scenario."""
        self.evaluations += 1
        P = self.plant(z)
        out = {}
        for name, sc in self.scenarios.items():
            r = self.sim.run(P, self.gains, sc)
            if not r.ok:
                out[name] = (float("inf"), float("inf"))
                continue
            spec = frozen_spectrum(self.sim.loop, r, self.sim.loop.pack(P, self.gains, sc),
                                  every=self.every)
            out[name] = (r.metrics["max_abs_error_m"], spec.worst)
        return out

    def errors(self, z) -> dict:
        return {k: v[0] for k, v in self.evaluate(z).items()}

    def constraints(self, z) -> np.ndarray:
        """Log-ratios to the paper's errors, then the worst hydraulic real parts."""
        e = self.evaluate(z)
        ratios = [math.log(e[n][0] / PAPER_PID_MAX_ERROR[n]) for n in PAPER_PID_MAX_ERROR]
        return np.array(ratios + [e[n][1] for n in PAPER_PID_MAX_ERROR])


class ConstraintCallback(ca.Callback):
    """Simulated constraints (log-ratios, hydraulic real parts) as a CasADi Function (FD)."""

    def __init__(self, model: MaxErrors):
        ca.Callback.__init__(self)
        self.model = model
        self.construct(
            "pid_fit_residuals",
            {"enable_fd": True, "fd_method": "central", "fd_options": {"h": 2e-3}},
        )

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(2, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(4, 1)

    def eval(self, arg):
        return [ca.DM(self.model.constraints(np.asarray(arg[0]).ravel()))]


def fit(model: MaxErrors, z0: np.ndarray, max_iter: int) -> dict:
    """Least leakage that matches both figures within ``FIT_TOLERANCE`` and is stable (IPOPT).

    The two published errors do not pin (w, Ct) down: along a curve of pairs, a larger valve gain
    is offset by a larger leakage. Among those pairs the fit takes the least leakage, the most
    plausible seal, subject to the damping margin.
    """
    base = model.base
    z = ca.MX.sym("z", 2)
    w, ct = ca.exp(z[0]), ca.exp(z[1])
    ku = math.sqrt(2) * base.discharge_coefficient / math.sqrt(base.density) * base.spool_gain * w
    kv = (
        model.gains.kp
        * ku
        * math.sqrt(0.5 * (base.supply_pressure - base.return_pressure))
        / base.area
    )
    damping = 4 * ct * base.bulk_modulus / (base.volume_1 + base.volume_2)
    simulated = ConstraintCallback(model)
    nlp = {"x": z, "f": z[1], "g": ca.vertcat(damping - STABILITY_MARGIN * kv, simulated(z))}
    opts = {
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.tol": 1e-6,
        "ipopt.acceptable_tol": 1e-4,
    }
    solver = ca.nlpsol("pid_calibration", "ipopt", nlp, opts)
    start = time.perf_counter()
    tol = math.log(FIT_TOLERANCE)
    sol = solver(
        x0=z0,
        lbg=[0.0, -tol, -tol, -ca.inf, -ca.inf],
        ubg=[ca.inf, tol, tol, -MODE_DECAY, -MODE_DECAY],
        lbx=[math.log(5e-3), math.log(1e-12)],
        ubx=[math.log(0.2), math.log(1e-9)],
    )
    stats = solver.stats()
    return {
        "z": np.asarray(sol["x"]).ravel(),
        "log_leakage": float(sol["f"]),
        "ipopt_status": stats["return_status"],
        "iterations": stats["iter_count"],
        "wall_s": time.perf_counter() - start,
    }


def grid_map(model: MaxErrors, ws, cts) -> dict:
    """Maximum errors and the stability margin over a grid of (w, Ct)."""
    rows = []
    for w in ws:
        for ct in cts:
            z = [math.log(w), math.log(ct)]
            e = model.errors(z)
            P = model.plant(z)
            rows.append(
                {
                    "area_gradient": w,
                    "leakage": ct,
                    **{f"{k}_m": v for k, v in e.items()},
                    "damping_over_kv": leakage_damping(P) / velocity_gain(P, model.gains.kp),
                }
            )
    return {"rows": rows}


def plot_map(grid: dict, fitted: PlantParams, path: Path) -> None:
    import matplotlib.pyplot as plt

    rows = grid["rows"]
    ws = sorted({r["area_gradient"] for r in rows})
    cts = sorted({r["leakage"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, name in zip(axes, PAPER_PID_MAX_ERROR):
        Z = (
            np.array(
                [
                    [
                        next(r for r in rows if r["area_gradient"] == w and r["leakage"] == c)[
                            f"{name}_m"
                        ]
                        for w in ws
                    ]
                    for c in cts
                ]
            )
            * 1e3
        )
        M = np.array(
            [
                [
                    next(r for r in rows if r["area_gradient"] == w and r["leakage"] == c)[
                        "damping_over_kv"
                    ]
                    for w in ws
                ]
                for c in cts
            ]
        )
        pc = ax.pcolormesh(
            np.array(ws) * 1e3, np.array(cts) * 1e11, np.log10(Z), shading="auto", cmap="viridis"
        )
        fig.colorbar(pc, ax=ax, label="log10 max |e| [mm]")
        cs = ax.contour(
            np.array(ws) * 1e3,
            np.array(cts) * 1e11,
            Z,
            levels=[PAPER_PID_MAX_ERROR[name] * 1e3],
            colors="w",
        )
        ax.clabel(cs, fmt="paper %.2f mm")
        ax.contour(
            np.array(ws) * 1e3, np.array(cts) * 1e11, M, levels=[1.0], colors="r", linestyles="--"
        )
        ax.plot(fitted.area_gradient * 1e3, fitted.leakage * 1e11, "r*", ms=14)
        ax.set_xlabel("area gradient w [mm]")
        ax.set_ylabel("leakage Ct [1e-11 m^3/(s Pa)]")
        ax.set_title(f"PID {name} (red dashed: 4 Ct beta/Vt = Kv)")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument("--short", action="store_true",
                    help="coarse grid and spectra, one IPOPT iteration (for tests)")
    ap.add_argument("--dt", type=float, default=1e-4, help="integration step [s]")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    defaults = PlantParams()
    base = defaults  # the fixed assumptions: every field but area_gradient and leakage
    # short (tests): a coarser step, a tenth of the spectra (eigenvalues were 40 % of the time),
    # a 2 x 2 map; the same code paths
    model = MaxErrors(base, dt=args.dt if not args.short else 2e-4, every=40 if args.short else 4)
    z0 = np.array([math.log(0.04), math.log(4e-11)])
    result = fit(model, z0, max_iter=1 if args.short else 30)  # short: 1 iteration, 3 was 55 runs
    fitted = model.plant(result["z"])
    errors = model.errors(result["z"])

    n = 2 if args.short else 9
    grid = grid_map(model, np.linspace(0.02, 0.06, n), np.geomspace(1e-11, 8e-11, n))
    plot_map(grid, fitted, args.out / "pid_calibration_map.png")

    checks = {}
    sim_fine = Simulator("pid", dt=1e-5 if not args.short else 1e-4)
    for name, sc in model.scenarios.items():
        r = sim_fine.run(fitted, model.gains, sc)
        spec = frozen_spectrum(
            sim_fine.loop, r, sim_fine.loop.pack(fitted, model.gains, sc), every=model.every
        )
        checks[name] = {
            "max_abs_error_m": r.metrics["max_abs_error_m"],
            "paper_m": PAPER_PID_MAX_ERROR[name],
            "ratio": r.metrics["max_abs_error_m"] / PAPER_PID_MAX_ERROR[name],
            "dt": sim_fine.dt,
            "hydraulic_mode_max_real_per_s": spec.worst,
            "hydraulic_mode_unstable_fraction": spec.unstable_fraction,
            "p1_range_Pa": [float(r["p1"].min()), float(r["p1"].max())],
            "p2_range_Pa": [float(r["p2"].min()), float(r["p2"].max())],
        }
    # the calibration must not rest on the friction model: repeat with no and with 4x friction
    friction = {}
    for amplitude in (0.0, 2000.0):
        varied = fitted.replace(friction_amplitude=amplitude)
        friction[f"{amplitude:g} N"] = {
            name: model.sim.run(varied, model.gains, sc).metrics["max_abs_error_m"]
            for name, sc in model.scenarios.items()
        }
    report = {
        "fitted": {"area_gradient": fitted.area_gradient, "leakage": fitted.leakage},
        "defaults_in_ehopt": {"area_gradient": defaults.area_gradient, "leakage": defaults.leakage},
        "fit": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in result.items()},
        "errors_at_fit_m": errors,
        "simulations": model.evaluations,
        "velocity_gain_per_s": velocity_gain(fitted, model.gains.kp),
        "leakage_damping_per_s": leakage_damping(fitted),
        "hydraulic_frequency_rad_s": fitted.hydraulic_frequency,
        "checks": checks,
        "friction_sensitivity_m": friction,
        "grid": grid["rows"],
        "short": args.short,
    }
    atomic_write_text(args.out / "pid_calibration.json", json.dumps(report, indent=2))
    lines = [
        "# PID calibration",
        "",
        f"Fitted area gradient w = {fitted.area_gradient:.5g} m, leakage Ct = {fitted.leakage:.4g} "
        f"m^3/(s Pa) (IPOPT: {result['ipopt_status']}, {result['iterations']} iterations, "
        f"{model.evaluations} simulations).",
        "",
        f"Velocity gain Kv = {report['velocity_gain_per_s']:.1f} 1/s; leakage damping "
        f"4 Ct beta/Vt = {report['leakage_damping_per_s']:.1f} 1/s; omega_h = "
        f"{fitted.hydraulic_frequency:.0f} rad/s.",
        "",
        "| scenario | simulated max e [mm] | paper [mm] | ratio | dt [s] "
        "| worst Re(hydraulic) [1/s] |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in checks.items():
        lines.append(
            f"| {name} | {c['max_abs_error_m'] * 1e3:.4f} | {c['paper_m'] * 1e3:.2f} | "
            f"{c['ratio']:.3f} | {c['dt']:g} | {c['hydraulic_mode_max_real_per_s']:.1f} |"
        )
    base = {name: c["max_abs_error_m"] for name, c in checks.items()}
    for label, errs in friction.items():
        change = max(abs(errs[n] / base[n] - 1) for n in base)
        lines.append(
            f"\nWith friction amplitude {label} instead of {fitted.friction_amplitude:g} N "
            f"the maximum errors change by at most {100 * change:.2g} %."
        )
    atomic_write_text(args.out / "pid_calibration.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
