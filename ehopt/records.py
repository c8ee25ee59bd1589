"""Frozen, validated parameter records with units, loaded from and saved to TOML.

Every numeric field of a record is declared with :func:`quantity`, which stores its unit, its
admissible range and a one-line justification in the field's metadata. A record checks each field on
construction and raises :class:`~ehopt.errors.InputError` naming the field, the value and the
expected range and unit. The same metadata drives the TOML reader, the documentation tables and the
symbolic parameter vectors used by the CasADi models.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any, ClassVar, Self

import casadi as ca
import numpy as np

from .errors import InputError

__all__ = ["quantity", "Record", "atomic_write_text", "toml_dumps", "read_toml"]


def quantity(
    default: float,
    unit: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    why: str = "",
    integer: bool = False,
) -> Any:
    """Declare a numeric record field with its unit, range and justification.

    Parameters
    ----------
    default : float
        Default value in SI units (or the unit given).
    unit : str
        Unit of the field, for messages and documentation (``"-"`` if dimensionless).
    lo, hi : float, optional
        Bounds of the admissible range; ``None`` means unbounded.
    lo_open, hi_open : bool
        Whether the bounds are excluded.
    why : str
        One-line justification of the default value (source or assumption).
    integer : bool
        Whether the field only takes whole numbers.
    """
    meta = {
        "unit": unit,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "why": why,
        "integer": integer,
    }
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: dict) -> str:
    """Human-readable range of a field, e.g. ``'a number > 0 kg'``."""
    lo, hi = meta["lo"], meta["hi"]
    kind = "a whole number" if meta["integer"] else "a finite number"
    unit = "" if meta["unit"] in ("", "-") else f" {meta['unit']}"
    if lo is None and hi is None:
        return f"{kind}{unit}"
    if hi is None:
        return f"{kind} {'>' if meta['lo_open'] else '>='} {lo:g}{unit}"
    if lo is None:
        return f"{kind} {'<' if meta['hi_open'] else '<='} {hi:g}{unit}"
    left = "(" if meta["lo_open"] else "["
    right = ")" if meta["hi_open"] else "]"
    return f"{kind} in {left}{lo:g}, {hi:g}{right}{unit}"


def _check_number(name: str, value: Any, meta: dict) -> float | int:
    expected = describe_range(meta)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(name, value, expected)
    try:
        value = float(value)
    except OverflowError:  # an integer beyond the double range
        raise InputError(name, value, expected) from None
    if not math.isfinite(value):
        raise InputError(name, value, expected)
    if meta["integer"]:
        if value != int(value):
            raise InputError(name, value, expected)
        value = int(value)
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and (value < lo or (meta["lo_open"] and value == lo)):
        raise InputError(name, value, expected)
    if hi is not None and (value > hi or (meta["hi_open"] and value == hi)):
        raise InputError(name, value, expected)
    return value


class Record:
    """Mixin for frozen dataclasses of validated quantities.

    Subclasses are ``@dataclass(frozen=True)`` classes whose numeric fields are declared with
    :func:`quantity`. They may override :meth:`_check` for constraints between fields and set
    ``toml_table`` to the name of the TOML table they are read from.
    """

    toml_table: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if "unit" in f.metadata:
                value = _check_number(self._label(f.name), getattr(self, f.name), f.metadata)
                object.__setattr__(self, f.name, value)
        self._check()

    def _check(self) -> None:
        """Constraints that involve several fields; raise :class:`InputError`."""

    @classmethod
    def _label(cls, name: str) -> str:
        return f"{cls.toml_table}.{name}" if cls.toml_table else name

    # -- field introspection -------------------------------------------------------------------
    @classmethod
    def quantity_fields(cls) -> tuple[dataclasses.Field, ...]:
        """The numeric fields, in declaration order (the order of :meth:`to_vector`)."""
        return tuple(f for f in dataclasses.fields(cls) if "unit" in f.metadata)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Names of the numeric fields, in vector order."""
        return tuple(f.name for f in cls.quantity_fields())

    def to_vector(self) -> np.ndarray:
        """Numeric fields as a float vector, in declaration order."""
        return np.array([float(getattr(self, n)) for n in self.names()], dtype=float)

    @classmethod
    def symbols(cls, prefix: str = "") -> tuple[ca.SX, dict[str, ca.SX]]:
        """A CasADi symbol vector for the numeric fields and a name -> element mapping.

        Each element is a scalar symbol named ``prefix.field`` (or just ``field``), so printed
        expressions read ``nominal.mass`` rather than ``p_5``.
        """
        names = cls.names()
        elems = [ca.SX.sym(f"{prefix}.{n}" if prefix else n) for n in names]
        return ca.vertcat(*elems) if elems else ca.SX(0, 1), dict(zip(names, elems))

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- dictionaries and TOML -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dictionary."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, defaults: Self | None = None) -> Self:
        """Build a record from a mapping; unknown keys are rejected.

        Parameters
        ----------
        data : dict
            Field values; missing fields take the default (or those of ``defaults``).
        defaults : Record, optional
            Record whose values fill the fields missing from ``data``.
        """
        if not isinstance(data, dict):
            raise InputError(cls.toml_table or cls.__name__, data, "a table of named values")
        valid = [f.name for f in dataclasses.fields(cls) if f.init]
        for key in data:
            if key not in valid:
                raise InputError(
                    cls._label(str(key)), data[key], f"no such key{did_you_mean(key, valid)}; "
                    f"valid keys: {', '.join(valid)}"
                )
        base = defaults.to_dict() if defaults is not None else {}
        base.update(data)
        return cls(**base)

    @classmethod
    def from_toml(
        cls, path: str | os.PathLike, *, defaults: Self | None = None, field: str | None = None
    ) -> Self:
        """Read a record from a TOML file (its table ``toml_table``, or the whole file).

        ``field`` names the option the path came from (``--params``) in error messages.
        """
        data = read_toml(path, field=field)
        if cls.toml_table:
            tables = [k for k, v in data.items() if isinstance(v, dict)]
            if cls.toml_table in data:
                extra = [k for k in data if k != cls.toml_table]
                if extra:
                    raise InputError(
                        f"{path}: {extra[0]}", data[extra[0]], f"only the table [{cls.toml_table}]"
                    )
                data = data[cls.toml_table]
            elif tables:  # a misspelt table ([plnat]) is not a key of the record
                raise table_error(path, tables[0], [cls.toml_table])
        return cls.from_dict(data, defaults=defaults)

    def to_toml(self, path: str | os.PathLike | None = None) -> str:
        """TOML text of the record (under its table); written atomically to ``path`` if given."""
        body = {k: v for k, v in self.to_dict().items()}
        text = toml_dumps({self.toml_table: body} if self.toml_table else body)
        if path is not None:
            atomic_write_text(path, text)
        return text


def did_you_mean(word: object, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` (difflib), or ''."""
    import difflib

    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def table_error(path, table: str, allowed) -> InputError:
    """The error for an unexpected top-level table, suggesting the closest allowed one."""
    import difflib

    allowed = sorted(allowed)
    close = difflib.get_close_matches(str(table), allowed, n=1, cutoff=0.5)
    names = ", ".join(f"[{a}]" for a in allowed)
    return InputError(
        str(path),
        f"[{table}]",
        f"only the table{'s' if len(allowed) > 1 else ''} {names}"
        + (f" (a misspelt table name? did you mean [{close[0]}]?)" if close else ""),
    )


def read_toml(path: str | os.PathLike, *, field: str | None = None) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into a one-line :class:`InputError`.

    The message names the file (and ``field``, the option it came from, when given).
    """
    text = os.fspath(path)
    label = field or "TOML file"
    if not str(text).strip():
        raise InputError(label, text, "the path of a readable TOML file (the path is empty)")
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(
            label, str(text), f"a readable TOML file ({exc.strerror or exc})"
        ) from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise InputError(str(path), "<binary data>", "a UTF-8 TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), "malformed TOML", f"valid TOML ({exc})") from None


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        # TOML floats need a fraction or an exponent; repr gives '1e-11' or '3.0' or '3'
        return text if any(c in text for c in ".eEn") else text + ".0"
    if isinstance(value, str):
        out = ['"']
        for ch in value:
            if ch == '"':
                out.append('\\"')
            elif ch == "\\":
                out.append("\\\\")
            elif ch == "\n":
                out.append("\\n")
            elif ch == "\t":
                out.append("\\t")
            elif ord(ch) < 0x20 or ord(ch) == 0x7F:
                out.append(f"\\u{ord(ch):04x}")
            else:
                out.append(ch)
        out.append('"')
        return "".join(out)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _toml_key(key: str) -> str:
    if key and all(c.isalnum() or c in "-_" for c in key) and key.isascii():
        return key
    return _toml_value(key)


def toml_dumps(data: dict[str, Any]) -> str:
    """Write a mapping of scalars, lists and (nested) tables as TOML text."""
    lines: list[str] = []

    def emit(table: dict[str, Any], prefix: tuple[str, ...]) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict)}
        if prefix and (scalars or not tables):
            if lines:
                lines.append("")
            lines.append("[" + ".".join(_toml_key(k) for k in prefix) + "]")
        for k, v in scalars.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in tables.items():
            emit(v, prefix + (k,))

    emit(data, ())
    return "\n".join(lines) + "\n"


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write text to ``path`` through a temporary file and a rename, so no half file is left."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _umask() -> int:
    """The process's umask (read without changing it where the system allows)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write bytes to ``path`` through a temporary file in the same folder and a rename."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file 0600; a written result gets the mode any new file would have
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
