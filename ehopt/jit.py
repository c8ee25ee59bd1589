"""Compile CasADi Functions to native code, with an on-disk cache.

:func:`compile_functions` generates C code for a set of Functions with CasADi's code generator,
compiles it once with the system C compiler into a shared library and loads it back with
``casadi.external``. Libraries are cached by a hash of the generated source, the compiler and its
flags, so a second run (in this or any later process) pays no compile time. Without a working C
compiler the Functions are returned as they are (CasADi's virtual machine, slower) and the result
says so.

The cache folder is ``$EHOPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehopt``, else ``~/.cache/ehopt``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .errors import CompileError

__all__ = ["Compiled", "compile_functions", "cache_dir", "compiler"]

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Folder holding compiled libraries."""
    env = os.environ.get("EHOPT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ehopt"


def compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set, else ``cc`` or ``gcc`` on the PATH, else None."""
    env = os.environ.get("CC")
    if env:
        return env
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


@dataclass(frozen=True)
class Compiled:
    """Functions ready to call.

    Attributes
    ----------
    functions : dict of str to casadi.Function
        The compiled Functions by name (or the originals when ``backend == "vm"``).
    backend : str
        ``"native"`` (compiled C) or ``"vm"`` (CasADi's interpreter).
    compile_s : float
        Seconds spent generating and compiling code now; 0 when found in the cache.
    library : Path or None
        The shared library loaded.
    """

    functions: dict
    backend: str
    compile_s: float
    library: Path | None


def _compiler_id(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return out.stdout.splitlines()[0] if out.stdout else cc
    except (OSError, subprocess.SubprocessError):
        return cc


def compile_functions(
    functions: list[ca.Function],
    *,
    name: str = "ehopt",
    flags: tuple[str, ...] = DEFAULT_FLAGS,
    use_cache: bool = True,
    backend: str = "auto",
) -> Compiled:
    """Generate, compile (or fetch from the cache) and load Functions.

    Parameters
    ----------
    functions : list of casadi.Function
        Functions to put in one library; names must be unique.
    name : str
        Stem of the generated file name (for people looking in the cache).
    flags : tuple of str
        Compiler flags.
    use_cache : bool
        Reuse a cached library with the same hash; when False always recompile.
    backend : {"auto", "native", "vm"}
        ``"vm"`` skips compilation; ``"native"`` fails without a compiler; ``"auto"`` falls back.

    Raises
    ------
    CompileError
        If ``backend="native"`` and no compiler works, or the compiler fails.
    """
    if backend not in ("auto", "native", "vm"):
        raise ValueError(f"backend must be auto, native or vm, not {backend!r}")
    if backend == "vm":
        return Compiled({f.name(): f for f in functions}, "vm", 0.0, None)
    cc = compiler()
    if cc is None:
        if backend == "native":
            raise CompileError("no C compiler found (set CC or install gcc)")
        return Compiled({f.name(): f for f in functions}, "vm", 0.0, None)

    start = time.perf_counter()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    key = hashlib.sha256(
        "\0".join([source, _compiler_id(cc), " ".join(flags), ca.__version__]).encode()
    ).hexdigest()[:20]
    folder = cache_dir()
    library = folder / f"{name}_{key}.so"
    compiled_now = False
    if not (use_cache and library.exists()):
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source)
            out = Path(tmp) / library.name
            proc = subprocess.run(
                [cc, *flags, str(src), "-o", str(out), "-lm"], capture_output=True, text=True
            )
            if proc.returncode != 0:
                if backend == "native":
                    raise CompileError(f"{cc} failed: {proc.stderr.strip()[:400]}")
                return Compiled({f.name(): f for f in functions}, "vm", 0.0, None)
            os.replace(out, library)  # atomic: concurrent processes never load a partial file
        compiled_now = True
    loaded = {f.name(): ca.external(f.name(), str(library)) for f in functions}
    elapsed = time.perf_counter() - start if compiled_now else 0.0
    return Compiled(loaded, "native", elapsed, library)
