"""Output folders, result sets, standard JSON and provenance: how every ehopt command writes.

Use these in every command that writes results (``simulate``, ``reproduce``, ``report``,
``derive``, and future ones such as ``tune`` or ``montecarlo``)::

    from ehopt.outputs import ResultFolder, check_output_dir, provenance, write_json

    out = check_output_dir(args.out)             # 1. before any computation (exit 2 if bad)
    result = compute(...)                        # 2. the work
    with ResultFolder(out, "pid-low-speed") as tmp:   # 3. one consistent set, swapped in
        write_json(tmp / "summary.json", {..., "provenance": provenance(plant=p, gains=g)})
        save_figure(fig, tmp / "plot.png")

API
---
:func:`check_output_dir` ``(path, field="--out") -> Path``
    Validates an output folder *before* any computation: not an existing file, no file among
    its parents, not under ``/proc``, ``/sys`` or ``/dev``, and creatable/writable (probed by
    creating and removing a temporary folder, which also catches read-only file systems and
    works when running as root). Raises :class:`ehopt.errors.InputError` (one line: field,
    value, what is expected); the CLI turns it into exit code 2.

:class:`ResultFolder` ``(path, set_name="results", field="--out")``
    Context manager yielding a temporary sibling folder ``.NAME.tmp-XXXX`` to write a result
    *set* into. On a normal exit the set is committed under an exclusive lock (``flock`` on the
    parent folder, so concurrent runs commit one after the other) with SIGINT/SIGTERM held back:

    * a new folder, or one holding only ehopt result sets (every entry recorded in
      ``.ehopt-sets.json``): the other sets' files are hard-linked into the temporary folder,
      this set's previous files are left out, and the two folders are exchanged atomically
      (``renameat2(RENAME_EXCHANGE)``), then the old one is deleted;
    * a folder that also holds entries of the user's (``--out .``, notes, other tools' files):
      this set's entries are renamed into place one by one and its previous files removed;
      nothing else is copied, moved or touched.

    So the folder holds complete sets: an interrupted or failed run removes its temporary folder
    and leaves the previous set intact; two concurrent runs never mix their files (the last to
    finish wins for a set they share); a rerun never leaves an old file of the same set beside
    new ones. A run killed with SIGKILL can leave a ``.NAME.tmp-*`` folder beside ``--out``,
    which a later commit removes once it is an hour old.

:func:`json_ready` / :func:`dumps_json` / :func:`write_json`
    Standard JSON: NaN and infinities become ``null`` (``allow_nan=False`` guarantees no bare
    ``NaN``/``Infinity``), numpy scalars and arrays become numbers and lists, paths strings,
    records (``to_dict``) tables. :func:`write_json` writes atomically with the user's umask.

:func:`provenance` ``(*, plant=None, scenario=None, gains=None, controller=None, **extra)``
    What produced a result: the ehopt, CasADi, numpy and Python versions, the command line,
    the UTC time, and the plant parameters, scenario and gains used (as tables).

:func:`file_mode` ``() -> int``
    ``0o666 & ~umask``: the mode new files get (``tempfile`` would give 0600); ehopt's atomic
    writers (:func:`ehopt.records.atomic_write_bytes`) apply it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from .errors import InputError

__all__ = [
    "check_output_dir",
    "ResultFolder",
    "json_ready",
    "dumps_json",
    "write_json",
    "provenance",
    "file_mode",
    "dir_mode",
]

_FORBIDDEN = (Path("/proc"), Path("/sys"), Path("/dev"))
MANIFEST = ".ehopt-sets.json"
"""File in an output folder recording which files belong to which result set."""
_STALE_S = 3600.0
_PROBE = ".ehopt-probe-"


def _umask() -> int:
    from .records import _umask as read_umask  # reads /proc/self/status: no set-and-restore race

    return read_umask()


def file_mode() -> int:
    """Permission bits of a new file under the current umask (``0o666 & ~umask``)."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """Permission bits of a new folder under the current umask (``0o777 & ~umask``)."""
    return 0o777 & ~_umask()


# -- output paths -------------------------------------------------------------------------------
def check_output_dir(path: str | os.PathLike, field: str = "--out") -> Path:
    """Validate an output folder before any computation; return it as a Path.

    Raises
    ------
    InputError
        If the path is an existing non-folder, lies under a file, under /proc, /sys or /dev,
        or cannot be created or written.
    """
    raw = os.fspath(path)
    if not raw or not str(raw).strip():
        raise InputError(field, raw, "a folder path")
    p = Path(raw).expanduser()
    resolved = p.resolve(strict=False)
    for bad in _FORBIDDEN:
        if resolved == bad or bad in resolved.parents:
            raise InputError(field, raw, f"a folder outside {bad} (a kernel file system)")
    if p.exists() and not p.is_dir():
        raise InputError(field, raw, "a folder (it is an existing file)")
    # the nearest existing ancestor must be a folder we can create things in
    anchor = resolved
    while not anchor.exists():
        anchor = anchor.parent
    if not anchor.is_dir():
        raise InputError(field, raw, f"a folder path ({anchor} is a file, not a folder)")
    # probe by creating a folder: catches read-only file systems and works for root too; an
    # existing output folder is probed inside and beside (the result set is swapped in there)
    probes = [resolved, resolved.parent] if resolved.exists() else [anchor]
    for where in probes:
        try:
            os.rmdir(tempfile.mkdtemp(prefix=_PROBE, dir=where))
        except FileNotFoundError:
            continue  # swapped away by a concurrent run meanwhile; its parent is probed
        except OSError as exc:
            raise InputError(
                field, raw, f"a writable folder ({where}: {exc.strerror or exc})"
            ) from None
    return p


# -- result sets ----------------------------------------------------------------------------------
def _libc():
    import ctypes.util  # here: ctypes.util imports subprocess, for every command

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    except OSError:  # pragma: no cover - no libc (not Linux)
        return None


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux renameat2); False if unsupported."""
    import ctypes

    libc = _libc()
    fn = getattr(libc, "renameat2", None) if libc is not None else None
    if fn is None:
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _link_tree(src: Path, dst: Path) -> None:
    """Hard-link (or copy where links fail) the file or folder ``src`` to ``dst``."""
    if src.is_dir() and not src.is_symlink():
        dst.mkdir(exist_ok=True)
        shutil.copystat(src, dst)
        for child in src.iterdir():
            _link_tree(child, dst / child.name)
        return
    if dst.exists() or dst.is_symlink():
        return
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
        return
    try:
        try:
            os.link(src, dst)
        except FileNotFoundError:
            raise
        except OSError:
            shutil.copy2(src, dst)
    except FileNotFoundError:
        pass  # removed meanwhile by someone else: nothing to keep


def _top_names(folder: Path) -> list[str]:
    return sorted(
        p.name
        for p in folder.iterdir()
        if p.name != MANIFEST and not p.name.startswith(_PROBE)
    )


def _read_manifest(folder: Path) -> dict[str, list[str]]:
    try:
        data = json.loads((folder / MANIFEST).read_text())
        return {str(k): [str(x) for x in v] for k, v in data.get("sets", {}).items()}
    except (OSError, ValueError, AttributeError, TypeError):
        return {}


@contextlib.contextmanager
def _locked(folder: Path):
    """Exclusive flock on a folder (released when the block ends)."""
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class ResultFolder:
    """Write a result set into a temporary folder; swap it into ``path`` on success.

    Parameters
    ----------
    path : path
        The output folder (validated with :func:`check_output_dir`).
    set_name : str
        Name of the set (e.g. ``"reproduce"`` or ``"pid-low-speed"``): a rerun of the same set
        replaces exactly the files of its previous run; other sets in the folder are kept.
    field : str
        Option name used in error messages.

    Examples
    --------
    >>> with ResultFolder("results", "demo") as tmp:      # doctest: +SKIP
    ...     write_json(tmp / "summary.json", {"x": float("nan")})
    """

    def __init__(self, path: str | os.PathLike, set_name: str = "results", field: str = "--out"):
        self.path = check_output_dir(path, field)
        self.set_name = set_name
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        target = self.path.resolve(strict=False)
        target.parent.mkdir(parents=True, exist_ok=True)
        self._target = target
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        os.chmod(self.tmp, dir_mode())
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        tmp = self.tmp
        assert tmp is not None
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        try:
            self._commit(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return False

    def _commit(self, tmp: Path) -> None:
        target = self._target
        new_files = _top_names(tmp)
        with _locked(target.parent), _interrupts_delayed():
            sets = _read_manifest(target) if target.is_dir() else {}
            previous = set(sets.get(self.set_name, ()))
            owned = {n for names in sets.values() for n in names}
            present = _top_names(target) if target.is_dir() else []
            foreign = [n for n in present if n not in owned]
            for other in list(sets):
                sets[other] = [n for n in sets[other] if n not in new_files]
                if not sets[other] or other == self.set_name:
                    del sets[other]
            sets[self.set_name] = new_files
            manifest = {"sets": dict(sorted(sets.items()))}
            if not target.exists():
                write_json(tmp / MANIFEST, manifest)
                os.rename(tmp, target)
            elif not foreign:
                # an ehopt results folder: exchange it whole (readers never see a mix)
                for name in present:
                    if name not in previous and name not in new_files:
                        _link_tree(target / name, tmp / name)  # other sets' files
                write_json(tmp / MANIFEST, manifest)
                _swap(tmp, target)
            else:
                # a folder with files of the user's: replace this set's entries one by one (under
                # the lock, Ctrl-C held back) and never copy or move anything else
                _replace_entries(tmp, target, new_files, previous - set(new_files))
                write_json(target / MANIFEST, manifest)
                shutil.rmtree(tmp, ignore_errors=True)
            _remove_stale(target)

    def files(self) -> list[Path]:
        """Paths of this set's files in the final folder (after the block)."""
        sets = _read_manifest(self._target)
        return [self.path / n for n in sets.get(self.set_name, ())]


def _swap(tmp: Path, target: Path) -> None:
    """Put the folder ``tmp`` in the place of ``target`` atomically; delete the old one."""
    if _exchange(tmp, target):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old folder
        return
    # without renameat2 (not Linux, or Linux < 3.15): two renames, undone if the second fails
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rmdir(old)
    os.rename(target, old)
    try:
        os.rename(tmp, target)
    except BaseException:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _replace_entries(tmp: Path, target: Path, new: list[str], stale: set[str]) -> None:
    """Move the new entries from ``tmp`` into ``target`` (each a rename) and drop stale ones."""
    for name in new:
        src, dst = tmp / name, target / name
        if dst.is_dir() and not dst.is_symlink():
            parked = tmp / f".old-{name}"
            os.rename(dst, parked)  # a folder cannot be replaced by rename while it has files
        try:
            os.replace(src, dst)
        except OSError as exc:
            if exc.errno != errno.EXDEV:
                raise
            shutil.move(str(src), str(dst))  # pragma: no cover - --out is a mount point
    for name in stale:
        _remove(target / name)


@contextlib.contextmanager
def _interrupts_delayed():
    """Hold back SIGINT/SIGTERM while a commit runs; deliver them when it is done."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    handlers = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handlers[sig] = signal.signal(sig, lambda num, frame: caught.append(num))
    try:
        yield
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if caught:
            os.kill(os.getpid(), caught[0])


def _remove_stale(target: Path) -> None:
    """Temporary folders of runs killed more than an hour ago."""
    now = time.time()
    for pattern in (f".{target.name}.tmp-*", f".{target.name}.old-*"):
        for p in target.parent.glob(pattern):
            try:
                if now - p.stat().st_mtime > _STALE_S:
                    shutil.rmtree(p, ignore_errors=True)
            except OSError:
                pass


# -- JSON ---------------------------------------------------------------------------------------
def json_ready(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` accepts with ``allow_nan=False``.

    NaN and infinities become None; numpy scalars/arrays become Python numbers/lists; tuples
    lists; paths strings; objects with ``to_dict`` (records) their dictionaries.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    try:
        import numpy as np

        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return json_ready(float(obj))
        if isinstance(obj, np.ndarray):
            return json_ready(obj.tolist())
    except ImportError:  # pragma: no cover
        pass
    if hasattr(obj, "to_dict"):
        return json_ready(obj.to_dict())
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_json(obj: Any, **kwargs) -> str:
    """``json.dumps`` of :func:`json_ready` (obj): never bare NaN/Infinity."""
    return json.dumps(json_ready(obj), allow_nan=False, **kwargs)


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> Path:
    """Write standard JSON atomically (temporary file, rename) with the user's umask."""
    from .records import atomic_write_text

    atomic_write_text(path, dumps_json(obj, indent=indent) + "\n")
    return Path(path)


# -- provenance ---------------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    import platform

    from . import __version__

    out = {"ehopt": __version__, "python": platform.python_version()}
    for mod in ("casadi", "numpy"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - optional
            out[mod] = "unavailable"
    return out


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed: ``ehopt ...`` for the console script and ``python -m ehopt``."""
    argv = list(sys.argv if argv is None else argv)
    if argv:
        head = Path(argv[0]).name
        if head in ("ehopt", "__main__.py", "-m") or head.startswith("ehopt"):
            argv[0] = "ehopt"
    return shlex.join(argv)


def provenance(
    *, plant=None, scenario=None, gains=None, controller: str | None = None, **extra
) -> dict:
    """What produced a result: versions, command line, time, plant, scenario and gains.

    Parameters
    ----------
    plant, scenario, gains : Record, optional
        Stored as their ``to_dict()`` tables.
    controller : str, optional
        Controller name.
    **extra
        Further JSON-ready entries (method, dt, backend, seed, ...).
    """
    rec: dict[str, Any] = {
        "versions": _versions(),
        "command": command_line(),
        "cwd": os.getcwd(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if controller is not None:
        rec["controller"] = controller
    for key, value in (("plant", plant), ("scenario", scenario), ("gains", gains)):
        if value is not None:
            rec[key] = value.to_dict() if hasattr(value, "to_dict") else value
    rec.update(extra)
    return json_ready(rec)
