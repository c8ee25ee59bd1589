"""Deliberately wrong implementations (issue 16) and the tests that must catch them.

Each mutant is a small monkeypatch applied before pytest imports anything of the tests; the
named tests must then FAIL (and pass on the real code). Not collected by pytest (no ``test_``
prefix); run one, or all, from the repository root::

    python tests/mutants.py lmi-returns-start          # runs its tests, expects failures
    python tests/mutants.py --all                      # every mutant (several minutes)
    python tests/mutants.py --list

Mutants that are cheap to run are also checked inside the default tests themselves (the test
runs its check on the real code and on the wrong version); this file holds the expensive ones
and, for the record, the cheap ones too.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lmi_returns_start():
    """solve_lmi returns the start gains (tuning that does nothing)."""
    import numpy as np

    from ehopt.tune import lmi

    real = lmi.solve_lmi

    def fake(problem, *a, **k):
        res = real(problem, *a, **k)
        res.values = np.array(problem.values(problem.start))
        return res
    lmi.solve_lmi = fake


def _no_u_check():
    """violations() without the |u| <= 0.8 u_max check."""
    from ehopt.tune import formulation

    real = formulation.violations

    def fake(problem, evals, extra=None):
        return [v for v in real(problem, evals, extra) if not v[0].startswith("max |u|")]
    formulation.violations = fake


def _p2_noise_is_p1():
    """p2's noise copied from p1 (the load pressure sees none)."""
    from ehopt.rig import noise as noise_mod

    real = noise_mod.noise_sequence

    def fake(rig, n, period):
        w = real(rig, n, period)
        w[:, 2] = w[:, 1]
        return w
    noise_mod.noise_sequence = fake
    import ehopt.sim.sampled as sampled

    sampled.noise_sequence = fake


def _quantiser_truncates():
    """The sensor quantiser truncates (floor) instead of rounding."""
    import casadi as ca

    from ehopt.rig import loop

    def fake(value, step):
        safe = ca.if_else(step > 0, step, 1.0)
        return ca.if_else(step > 0, safe * ca.floor(value / safe), value)
    loop.quantise = fake


def _kernel_drops_pressure_noise():
    """The batched rig kernel gets no pressure noise (only the position noise)."""
    from ehopt.sim import batch

    real = batch._noise_block

    def fake(rigs, n_samples, period):
        out = real(rigs, n_samples, period)
        out[:, 1:, :] = 0.0
        return out
    batch._noise_block = fake


def _worst_file_loses_noise_seed():
    """The worst-case params files keep the preset's noise seed, not the sample's."""
    from ehopt.robust import output

    real = output.write_plant_file

    def fake(path, plant, nominal, comment="", rig=None):
        return real(path, plant, nominal, comment, None if rig is None else rig.replace(seed=0))
    output.write_plant_file = fake


def _quantiles_are_median():
    """p95 = p99 = median."""
    import numpy as np

    from ehopt.robust import montecarlo

    real = montecarlo.MonteCarloResult.quantiles

    def fake(self):
        out = real(self)
        for q in out.values():
            q["p95"] = q["p99"] = q["median"]
        return out
    montecarlo.MonteCarloResult.quantiles = fake
    del np


def _half_spread():
    """Uniform draws z ~ U(-0.5, 0.5): half the stated spread."""
    from ehopt.robust import spreads

    real = spreads.SpreadSet.draws

    def fake(self, seed, index):
        return 0.5 * real(self, seed, index)
    spreads.SpreadSet.draws = fake


def _adaptive_plus_sigma_no_projection():
    """Adaptive weight rates with +sigma W (wrong sign) and no projection."""
    from ehopt.controllers import adaptive

    adaptive._project = lambda w, rate, bound: rate  # noqa: E731
    real = adaptive.RBFSMESOAdaptive.build

    def build(self, ctx, G):
        G = dict(G)
        G["sigma_f2"], G["sigma_g"] = -G["sigma_f2"], -G["sigma_g"]
        return real(self, ctx, G)
    adaptive.RBFSMESOAdaptive.build = build


MUTANTS = {
    "lmi-returns-start": (_lmi_returns_start, [
        "tests/test_tune.py::test_cli_tune_lmi_writes_gains_usable_by_simulate_and_claims"]),
    "no-u-check": (_no_u_check, ["tests/test_tune_answers.py::test_violations_each_constraint"]),
    "p2-noise-is-p1": (_p2_noise_is_p1, [
        "tests/test_rig_answers.py::test_noise_channels_are_uncorrelated"]),
    "quantiser-truncates": (_quantiser_truncates, [
        "tests/test_rig_answers.py::test_quantisation_rounds_to_the_nearest_step"]),
    "kernel-drops-pressure-noise": (_kernel_drops_pressure_noise, [
        "tests/test_montecarlo_answers.py::test_batched_equals_single_for_the_pressure_laws"]),
    "worst-file-loses-noise-seed": (_worst_file_loses_noise_seed, [
        "tests/test_montecarlo_answers.py::"
        "test_worst_case_file_reruns_the_rig_sample_with_its_noise_seed"]),
    "quantiles-are-median": (_quantiles_are_median, [
        "tests/test_montecarlo_answers.py::test_quantiles_are_those_of_the_samples"]),
    "half-spread": (_half_spread, [
        "tests/test_montecarlo_answers.py::test_uniform_draws_span_the_stated_spread"]),
    "adaptive-plus-sigma-no-projection": (_adaptive_plus_sigma_no_projection, [
        "tests/test_adaptive_law.py"]),
}


def run(name: str) -> bool:
    """Run the mutant's tests in a fresh interpreter with the patch applied; True if caught."""
    code = (f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); import mutants; "
            f"mutants.MUTANTS[{name!r}][0](); import pytest; "
            f"sys.exit(pytest.main(['-q', '-x', '-p', 'no:cacheprovider', "
            f"*{MUTANTS[name][1]!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    tail = lines[-1:] or [proc.stderr[-300:]]
    first = next((ln for ln in lines if ln.startswith("E ")), "")
    caught = proc.returncode == 1
    print(f"{name}: {'CAUGHT' if caught else 'NOT CAUGHT'} (pytest exit {proc.returncode}: "
          f"{tail[0]})\n  {first}")
    return caught


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args or args == ["--list"]:
        for k, (f, tests) in MUTANTS.items():
            print(f"{k}: {f.__doc__} -> {' '.join(tests)}")
        sys.exit(0)
    names = list(MUTANTS) if args == ["--all"] else args
    sys.exit(0 if all([run(n) for n in names]) else 1)
