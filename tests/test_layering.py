"""The package's layering: no import circles, and no command imports what it does not need.

Both read the code the way the before-stop hook does (the AST of every module, imports inside
functions included), so a lazy import inside a function cannot hide a circle.
"""

import ast
import functools
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ehopt"


def _modules() -> dict[str, Path]:
    mods = {}
    for f in PACKAGE.rglob("*.py"):
        name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
        mods[name[: -len(".__init__")] if name.endswith(".__init__") else name] = f
    return mods


def _edges(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the ehopt modules it imports (``import``/``from``, at any depth).

    An import of a package's name (``from ..controllers import get_controller``) counts as an
    import of the submodule when one has that name, else of the package; imports *of* a
    package's ``__init__`` are left out, as in the hook (a package is a namespace, not a floor).
    """
    packages = {m for m, f in mods.items() if f.name == "__init__.py"}
    edges = {m: set() for m in mods}
    for m, f in mods.items():
        base = m.split(".") if m in packages else m.split(".")[:-1]
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                stem = base[: len(base) - node.level + 1] if node.level else []
                t = ".".join(stem + ([node.module] if node.module else []))
                targets = [f"{t}.{a.name}" if f"{t}.{a.name}" in mods else t for a in node.names]
            edges[m].update(t for t in targets if t in mods and t != m and t not in packages)
    return edges


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One circle through each module that is on one (depth-first search)."""
    found, seen = [], set()
    for start in sorted(edges):
        stack, visited = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for w in sorted(edges[node]):
                if w == start:
                    key = frozenset(path)
                    if key not in seen:
                        seen.add(key)
                        found.append(path + [start])
                elif w not in visited:
                    visited.add(w)
                    stack.append((w, path + [w]))
    return found


@functools.cache
def _graph() -> dict[str, set[str]]:
    return _edges(_modules())


def test_no_import_circles():
    circles = _circles(_graph())
    assert not circles, "import circles (each module must import only from below; move what " \
        "both sides need to a module below them):\n" + "\n".join(" -> ".join(c) for c in circles)


def test_the_circle_check_finds_a_circle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(edges) == [["a", "b", "c", "a"]]
    edges = _graph()
    # a function-level import is an edge; the shared helper sits below the commands
    assert "ehopt.robust.dask_runner" in edges["ehopt.robust.montecarlo"]
    assert "ehopt.controllers.gainsfile" in edges["ehopt.robust.cli"]
    assert "ehopt.cli" not in edges["ehopt.robust.cli"] | edges["ehopt.tune.cli"]


def test_the_documented_layering_names_every_module():
    text = (ROOT / "docs" / "architecture.md").read_text()
    floors = text[text.index("```\nfloor 6"): text.index("floor 0")]
    floors += text[text.index("floor 0"):].split("```")[0]
    words = set(re.findall(r"[a-z_]+", floors))
    missing = sorted(m for m, f in _modules().items()
                     if f.stem not in {"__init__", "__main__"} and f.stem not in words)
    assert not missing, f"modules not placed on a floor in docs/architecture.md: {missing}"


_PROBE = """
import sys
from ehopt.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
print(code, " ".join(m for m in sys.modules if m.split(".")[0] in {FAMILIES}))
"""
_FAMILIES = {"casadi", "numpy", "scipy", "cvxpy", "matplotlib", "dask", "distributed", "mpmath"}
_HEAVY = {"scipy.stats", "cvxpy", "matplotlib"}  # 0.5-2.4 s each on the shared machine


def _imported(argv: list[str], cwd: Path = ROOT) -> tuple[int, set[str]]:
    probe = _PROBE.replace("{FAMILIES}", repr(_FAMILIES))
    env = {**os.environ, "CC": "false"}  # nothing compiled: the imports are the question
    proc = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env=env)
    code, _, names = proc.stdout.strip().splitlines()[-1].partition(" ")
    return int(code), set(names.split())


_SCIPY = {"scipy"}  # scipy.special alone is 0.3-1 s; scipy.stats 0.5-2 s


@pytest.mark.parametrize("argv,code,forbidden", [
    # nothing numeric at all: the version, the list of commands, a command's help
    (["--version"], 0, _FAMILIES),
    (["--help"], 0, _FAMILIES),
    (["verify", "--help"], 0, _FAMILIES),
    (["identify", "--help"], 0, _FAMILIES),
    (["montecarlo", "--help"], 0, _HEAVY | {"dask", "distributed", "mpmath"}),
    (["tune", "--help"], 0, _HEAVY),
    # claim (a): the verifier needs CasADi and mpmath, no SciPy (its Sobol points are
    # ehopt.verify.sobol's), at every level
    (["verify", "proofs/step1-paper-eq25.toml", "--no-write"], 0,
     _HEAVY | _SCIPY | {"dask", "distributed"}),
    (["verify", "proofs/step1-paper-eq25.toml", "--level", "sample"], 3,
     _HEAVY | _SCIPY | {"dask", "distributed"}),
    (["derive", "--controller", "pid"], 0, _HEAVY | _SCIPY | {"mpmath"}),
    # a short run without --out plots nothing (CC=false: the virtual machine, no compile)
    (["simulate", "--duration", "0.01", "--dt", "1e-3"], 0, _HEAVY | _SCIPY | {"mpmath", "dask"}),
    # every command's bad input: refused before the machinery of its work is imported
    (["simulate", "--dt", "1e-300"], 2, _HEAVY | _SCIPY | {"mpmath", "dask"}),
    (["reproduce", "--duration", "1e-5"], 2, _HEAVY | _SCIPY | {"mpmath", "dask"}),
    (["report", "--proofs", "no-such-folder"], 2, _HEAVY | _SCIPY | {"dask"}),
    (["identify", "no-such-log.csv"], 2, _HEAVY | _SCIPY | {"mpmath", "dask"}),
    # refused by its cost estimate, before anything is built
    (["montecarlo", "--spread", "0.1", "--n", "100000000"], 2, _HEAVY | {"dask", "mpmath"}),
    (["tune", "--bound", "1e-4", "--method", "nope"], 2, _HEAVY),
], ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else "")
def test_a_command_imports_only_what_it_needs(argv, code, forbidden):
    got, modules = _imported(argv)
    assert got == code
    assert not modules & forbidden, f"ehopt {' '.join(argv)} imported {modules & forbidden}"
