"""Params files: the ``[plant]`` and ``[rig]`` tables, and named presets such as ``rig``.

Every command that takes ``--params`` resolves it here, so a preset name works wherever a file
does. A name without ``.toml`` that is not an existing file is looked up among the presets shipped
in ``ehopt/data/`` (:data:`PRESETS`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..errors import InputError
from ..params import PlantParams
from ..records import read_toml, table_error
from .params import RigParams

__all__ = ["ParamSet", "PRESETS", "resolve_params", "load_params"]

PRESETS = {"rig": "rig.toml"}
"""Named params files shipped with ehopt: name -> file in ``ehopt/data/``."""


@dataclass(frozen=True)
class ParamSet:
    """What a params file holds: the true plant and the rig effects (ideal if absent)."""

    plant: PlantParams
    rig: RigParams
    source: str = "defaults"
    """The ``--params`` value it was read from (a path or a preset name), or ``defaults``."""
    nominal: PlantParams | None = None
    """The controller's model from a ``[nominal]`` table (the worst cases of ``ehopt
    montecarlo``), or None: the controller then models the true plant."""


def resolve_params(spec: str | os.PathLike) -> Path:
    """Path of a params file given by path or by preset name (``"rig"``)."""
    text = str(spec)
    if not text.strip():  # Path("") is the current folder, which exists
        raise InputError("--params", text, f"a TOML file or a preset name "
                         f"({', '.join(sorted(PRESETS))}); the path is empty")
    path = Path(text)
    if text.endswith(".toml") or path.exists():
        return path
    if text in PRESETS:
        return Path(str(resources.files("ehopt") / "data" / PRESETS[text]))
    raise InputError(
        "params", text, f"a TOML file or a preset name ({', '.join(sorted(PRESETS))})"
    )


def load_params(spec: str | os.PathLike | None = None) -> ParamSet:
    """Read a params file or preset: ``[plant]`` (missing keys: defaults), optional ``[rig]`` and
    optional ``[nominal]`` (the controller's model when it differs from the true plant).

    ``None`` gives the defaults: the paper's plant, ideal rig. A file with neither table is read as
    a bare plant table, as :meth:`PlantParams.from_toml` does.
    """
    if spec is None:
        return ParamSet(PlantParams(), RigParams())
    path = resolve_params(spec)
    data = read_toml(path, field="--params")
    tables = [k for k, v in data.items() if isinstance(v, dict)]
    if not ({"plant", "rig", "nominal"} & set(data)):
        if tables:  # a misspelt [plnat] is a table, not a plant key
            raise table_error(path, tables[0], ("plant", "rig", "nominal"))
        return ParamSet(PlantParams.from_dict(data), RigParams(), str(spec))
    for key in data:
        if key not in ("plant", "rig", "nominal"):
            raise table_error(path, key, ("plant", "rig", "nominal"))
    return ParamSet(
        PlantParams.from_dict(data.get("plant", {})),
        RigParams.from_dict(data.get("rig", {})),
        str(spec),
        PlantParams.from_dict(data["nominal"]) if "nominal" in data else None,
    )
