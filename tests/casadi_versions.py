"""Run the batched C emitter's tests against several CasADi versions (issue 17.1).

Usage::

    pip install --no-deps --target /tmp/casadi360 casadi==3.6.0     # one folder per version
    pip install --no-deps --target /tmp/casadi372 casadi==3.7.2
    python tests/casadi_versions.py /tmp/casadi360 /tmp/casadi372 [--out results.json]

For each folder (and the installed CasADi, named ``installed``) it runs, in a subprocess with the
folder first on ``PYTHONPATH`` and this checkout second, ``tests/test_cemit.py`` (every operation
of the emitter against CasADi's own evaluation, refusal of unsupported ops, the fallback) and the
batched-against-single-run agreement tests of ``tests/test_montecarlo.py`` (ideal and rig loop:
the whole kernel built from the instruction list of this CasADi). It prints one line per version
(version, passed/failed, seconds) and exits 1 if any failed. Not collected by pytest (its name
does not start with ``test_``): it compiles every kernel once per CasADi version, minutes of CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ["tests/test_cemit.py",
         "tests/test_montecarlo.py::test_batched_figures_equal_single_runs",
         "tests/test_montecarlo.py::test_batched_rig_runs_equal_single_runs",
         "tests/test_simulate.py::test_the_one_lane_kernel_computes_what_the_casadi_chunk_computes"]


def run(folder: str | None) -> dict:
    """Run the tests with CasADi from ``folder`` (None: the installed one)."""
    path = [folder] if folder else []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*path, str(ROOT)])}
    version = subprocess.run([sys.executable, "-c", "import casadi; print(casadi.__version__, "
                              "casadi.__file__)"], env=env, capture_output=True, text=True)
    if version.returncode:
        return {"folder": folder, "version": None, "ok": False,
                "summary": version.stderr.strip().splitlines()[-1]}
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *TESTS],
                          env=env, capture_output=True, text=True, cwd=ROOT)
    lines = proc.stdout.strip().splitlines()
    summary = next((ln for ln in reversed(lines) if re.search(r"passed|failed|error", ln)),
                   lines[-1] if lines else proc.stderr.strip())
    return {"folder": folder, "version": version.stdout.split()[0],
            "casadi_file": version.stdout.split()[1], "ok": proc.returncode == 0,
            "summary": summary.strip("= "), "wall_s": round(time.perf_counter() - start, 1),
            "failures": [ln for ln in lines if ln.startswith("FAILED")]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", help="pip --target folders, one CasADi each")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args(argv)
    results = []
    for folder in [None, *args.folders]:
        r = run(folder)
        results.append(r)
        print(f"casadi {r['version']} ({folder or 'installed'}): {r['summary']}"
              + (f" in {r['wall_s']} s" if "wall_s" in r else ""), flush=True)
        for line in r.get("failures", []):
            print("   ", line)
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")
    return 0 if all(r["ok"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
