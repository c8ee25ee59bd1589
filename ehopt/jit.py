"""Compile CasADi Functions to native code, with a self-healing on-disk cache.

:func:`compile_functions` generates C code for a set of Functions with CasADi's code generator,
compiles it once with the system C compiler into a shared library and loads it back with
``casadi.external``. Libraries are cached by a hash of the generated source, the compiler and its
flags, so a second run (in this or any later process) pays no compile time.

Nothing fails silently and nothing damaged is ever loaded:

* Every library is compiled into a temporary file and renamed into place; its SHA-256 checksum
  is written beside it (``NAME.so.sha256``) *last*, so a library without a matching checksum is
  incomplete or damaged (cut in half, emptied, overwritten). Such a library is never passed to
  the dynamic loader (which can die with SIGBUS on a truncated file): it is recompiled once,
  with a one-line note on stderr. A library that fails to load after a fresh compile falls back
  to CasADi's virtual machine, with a note.
* An unusable cache folder (``$EHOPT_CACHE_DIR`` naming a file, a read-only place, /proc, ...)
  falls back to a private temporary cache for this process, with a note.
* ``$CC`` naming a missing or broken compiler (or no compiler at all) falls back to the virtual
  machine, with a note; never a traceback.
* :class:`Compiled` says which backend runs and why (``backend``, ``cached``, ``note``), and the
  command line's summaries print it.

The cache folder is ``$EHOPT_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehopt``, else ``~/.cache/ehopt``.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .errors import CompileError

__all__ = ["Compiled", "NativeLibrary", "compile_functions", "build_library", "cache_dir",
           "compiler", "usable_cache_dir", "target_id"]

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared")

_notes_said: set[str] = set()
_private_cache: Path | None = None


def _note(text: str) -> str:
    """Print a one-line note on stderr (once per process for the same text); return it."""
    line = " ".join(text.split())
    if line not in _notes_said:
        _notes_said.add(line)
        print(f"ehopt: note: {line}", file=sys.stderr, flush=True)
    return line


def cache_dir() -> Path:
    """Folder holding compiled libraries (as configured; see :func:`usable_cache_dir`)."""
    env = os.environ.get("EHOPT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ehopt"


def _writable(folder: Path) -> str | None:
    """None if ``folder`` exists (or was created) and takes new files, else the reason."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(prefix=".probe-", dir=folder))
        return None
    except OSError as exc:
        return exc.strerror or str(exc)


def usable_cache_dir() -> tuple[Path | None, str]:
    """The cache folder to use and a note ('' if it is the configured one).

    Falls back to a private temporary folder (one per process, removed when it exits) when
    the configured one cannot be created or written; returns
    ``(None, note)`` if even that fails.
    """
    global _private_cache
    folder = cache_dir()
    resolved = folder.resolve(strict=False)
    bad = next((b for b in ("/proc", "/sys", "/dev") if str(resolved).startswith(b + "/")
                or str(resolved) == b), None)
    why = f"under {bad}" if bad else _writable(folder)
    if why is None:
        return folder, ""
    if _private_cache is None or _writable(_private_cache) is not None:
        try:
            _private_cache = Path(tempfile.mkdtemp(prefix="ehopt-cache-"))
            atexit.register(shutil.rmtree, _private_cache, True)  # private: gone with us
        except OSError:
            _private_cache = None
    if _private_cache is None:
        return None, f"cache folder {folder} is unusable ({why}) and no temporary folder works"
    return _private_cache, (
        f"cache folder {folder} is unusable ({why}); using the private temporary cache "
        f"{_private_cache} (set EHOPT_CACHE_DIR to a writable folder to keep compiled code)"
    )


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
    cached : bool
        True when the library came from the cache (nothing compiled now).
    note : str
        Why the backend is not the expected one (fallbacks, recompiles); '' otherwise.
    """

    functions: dict
    backend: str
    compile_s: float
    library: Path | None
    cached: bool = False
    note: str = ""

    def describe(self) -> str:
        """One phrase for summaries: 'compiled C (cached)', 'CasADi VM (reason)', ..."""
        if self.backend == "native":
            how = "cached" if self.cached else f"compiled now in {self.compile_s:.3g} s"
            return f"compiled C ({how})"
        return "CasADi virtual machine" + (f" ({self.note})" if self.note else "")


def _compiler_id(argv: list[str]) -> str:
    try:
        out = subprocess.run([*argv, "--version"], capture_output=True, text=True, timeout=30)
        return out.stdout.splitlines()[0] if out.stdout else " ".join(argv)
    except (OSError, subprocess.SubprocessError):
        return " ".join(argv)


_targets: dict[tuple, str] = {}


def target_id(argv: list[str], flags: tuple[str, ...]) -> str:
    """What ``-march=native`` means on this CPU, for cache keys ('' without that flag).

    A library built with ``-march=native`` on one CPU can die with SIGILL on another (a cache
    shared between machines), so the key holds a hash of the target options the compiler picks
    here (``CC -march=native -Q --help=target``), or of the CPU flags in /proc/cpuinfo when the
    compiler cannot tell (clang has no ``-Q --help=target``).
    """
    if "-march=native" not in flags and "-mcpu=native" not in flags:
        return ""
    key = tuple(argv)
    if key not in _targets:
        text = ""
        try:
            out = subprocess.run([*argv, "-march=native", "-Q", "--help=target"],
                                 capture_output=True, text=True, timeout=30)
            text = out.stdout if out.returncode == 0 else ""
        except (OSError, subprocess.SubprocessError):
            pass
        if not text:
            try:
                text = "\n".join(ln for ln in Path("/proc/cpuinfo").read_text().splitlines()
                                 if ln.startswith(("flags", "Features", "model name")))
            except OSError:
                text = "unknown cpu"
        _targets[key] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return _targets[key]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _checksum_path(library: Path) -> Path:
    return library.with_name(library.name + ".sha256")


def _verified(library: Path) -> str | None:
    """None if the library matches the checksum written after it, else what is wrong."""
    if not library.exists():
        return "missing"
    try:
        expected = _checksum_path(library).read_text().strip()
    except OSError:
        return "no checksum beside it (incomplete write or an older ehopt)"
    try:
        actual = _sha256(library)
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if actual != expected:
        return f"checksum mismatch ({library.stat().st_size} bytes)"
    return None


def _vm(functions, reason: str, backend: str) -> Compiled:
    """The uncompiled Functions, after a note saying why (or CompileError for "native")."""
    if backend == "native":
        raise CompileError(reason)
    _note(f"{reason}; using CasADi's virtual machine (slower)")
    return Compiled({f.name(): f for f in functions}, "vm", 0.0, None, False, reason)


def _compile(argv, flags, source: str, library: Path, libs=("-lm",)) -> str | None:
    """Compile into a temporary file, rename, write the checksum last; None or the error."""
    folder = library.parent
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
        src = Path(tmp) / (library.stem + ".c")
        src.write_text(source)
        out = Path(tmp) / library.name
        try:
            proc = subprocess.run(
                [*argv, *flags, str(src), "-o", str(out), *libs], capture_output=True, text=True
            )
        except OSError as exc:
            return f"{' '.join(argv)} could not run ({exc.strerror or exc})"
        if proc.returncode != 0 or not out.exists():
            err = " ".join((proc.stderr or proc.stdout or "").split())[:200]
            return f"{' '.join(argv)} failed (exit {proc.returncode}{': ' + err if err else ''})"
        digest = _sha256(out)
        os.replace(out, library)  # atomic: concurrent processes never see a partial file
        ck = Path(tmp) / "checksum"
        ck.write_text(digest + "\n")
        os.replace(ck, _checksum_path(library))  # last: marks the library complete
    return None


LOCK_WAIT_S = 900.0
"""Longest wait for another process compiling the same library; then compile anyway."""


@contextlib.contextmanager
def _compile_lock(library: Path):
    """Hold an advisory lock on ``NAME.so.lock`` while one process compiles ``library``.

    Parallel processes (pytest-xdist workers, Monte Carlo or Dask workers, two shells) that miss
    the cache for the same key would otherwise each compile the same source; with the lock the
    second waits and then finds the first one's library. The lock is only an economy: the
    library's correctness rests on the atomic rename and the checksum, so when locking is not
    possible (no ``fcntl``, an unwritable lock file) or takes longer than :data:`LOCK_WAIT_S`,
    the process compiles without it. The kernel releases the lock when its holder dies.
    """
    try:
        import fcntl
        handle = open(library.with_name(library.name + ".lock"), "a")  # noqa: SIM115
    except (ImportError, OSError):
        yield
        return
    with handle:
        deadline = time.monotonic() + LOCK_WAIT_S
        locked = False
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
                break
            except OSError:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
        try:
            yield
        finally:
            if locked:
                fcntl.flock(handle, fcntl.LOCK_UN)


def _load(functions, library: Path):
    return {f.name(): ca.external(f.name(), str(library)) for f in functions}


@dataclass(frozen=True)
class NativeLibrary:
    """A compiled shared library, loaded (see :func:`build_library`).

    Attributes
    ----------
    loaded : object
        What the ``load`` callable returned for the library.
    library : Path
        The shared library (in the cache folder).
    compile_s : float
        Seconds spent compiling now; 0 when found in the cache.
    cached : bool
        True when the library came from the cache.
    note : str
        Notes given on the way (unusable cache folder, damaged library recompiled); '' otherwise.
    """

    loaded: object
    library: Path
    compile_s: float
    cached: bool
    note: str = ""


def build_library(
    source: str,
    load,
    *,
    name: str,
    flags: tuple[str, ...] = DEFAULT_FLAGS,
    libs: tuple[str, ...] = ("-lm",),
    use_cache: bool = True,
) -> NativeLibrary:
    """Compile C ``source`` into a cached shared library and ``load`` it, or raise why not.

    The cache's guarantees (module docstring) hold: the key hashes the source, the compiler, its
    flags, what ``-march=native`` resolves to (:func:`target_id`) and the CasADi version; a
    library is written to a temporary file, renamed, and its checksum written last; a library
    whose checksum does not match, or which does not load, is recompiled once with a note; an
    unusable cache folder falls back to a private temporary one with a note.

    Parameters
    ----------
    source : str
        C source.
    load : callable
        ``load(path)`` -> the loaded object; any exception counts as a load failure.
    name : str
        Stem of the file name.
    flags, libs : tuple of str
        Compiler flags (before the source) and libraries (after it).
    use_cache : bool
        Reuse a cached library with the same key; when False always recompile.

    Raises
    ------
    CompileError
        With a one-line reason: no compiler, a missing or failing compiler, no usable cache
        folder, or a freshly compiled library that does not load.
    """
    cc = compiler()
    if cc is None:
        raise CompileError("no C compiler found (set CC or install gcc)")
    try:
        argv = shlex.split(cc)
    except ValueError:
        argv = []
    if not argv or shutil.which(argv[0]) is None:
        raise CompileError(f"compiler CC={cc!r} not found")
    folder, cache_note = usable_cache_dir()
    if cache_note:
        _note(cache_note)
    if folder is None:
        raise CompileError("no usable cache folder")
    start = time.perf_counter()
    key = hashlib.sha256("\0".join([
        source, _compiler_id(argv), " ".join(flags), " ".join(libs), target_id(argv, flags),
        ca.__version__]).encode()).hexdigest()[:20]
    library = folder / f"{name}_{key}.so"
    note = cache_note
    problem = "missing"
    if use_cache:
        problem = _verified(library)
        if problem is None:
            try:
                return NativeLibrary(load(library), library, 0.0, True, note)
            except Exception as exc:  # noqa: BLE001 - any load failure: recompile once
                problem = f"does not load ({' '.join(str(exc).split())[:120]})"
    with _compile_lock(library):
        if use_cache and problem == "missing" and _verified(library) is None:
            # another process compiled it while this one waited for the lock
            try:
                return NativeLibrary(load(library), library, time.perf_counter() - start, True,
                                     note)
            except Exception as exc:  # noqa: BLE001
                problem = f"does not load ({' '.join(str(exc).split())[:120]})"
        if use_cache and problem != "missing":
            note = _note(f"cached library {library} is damaged ({problem}); recompiling")
        error = _compile(argv, flags, source, library, libs)
    if error is not None:
        raise CompileError(error)
    try:
        loaded = load(library)
    except Exception as exc:  # noqa: BLE001
        msg = " ".join(str(exc).split())[:160]
        raise CompileError(f"freshly compiled {library} does not load ({msg})") from None
    return NativeLibrary(loaded, library, time.perf_counter() - start, False, note)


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
        ``"vm"`` skips compilation; ``"native"`` raises instead of falling back; ``"auto"``
        falls back to the virtual machine with a note on stderr.

    Raises
    ------
    CompileError
        If ``backend="native"`` and no compiler works, or the compiler fails.
    """
    if backend not in ("auto", "native", "vm"):
        raise ValueError(f"backend must be auto, native or vm, not {backend!r}")
    if backend == "vm":
        return Compiled({f.name(): f for f in functions}, "vm", 0.0, None, False, "requested")
    start = time.perf_counter()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    gen_s = time.perf_counter() - start
    try:
        lib = build_library(gen.dump(), lambda path: _load(functions, path), name=name,
                            flags=flags, use_cache=use_cache)
    except CompileError as exc:
        return _vm(functions, str(exc), backend)
    compile_s = 0.0 if lib.cached else gen_s + lib.compile_s
    return Compiled(lib.loaded, "native", compile_s, lib.library, lib.cached, lib.note)
