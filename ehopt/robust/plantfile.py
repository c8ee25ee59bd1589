"""Params files of single runs: ``[plant]`` (true), ``[nominal]`` (controller's model), ``[rig]``.

``ehopt simulate --params FILE`` (:func:`ehopt.rig.load_params`) gives the controller the
``[nominal]`` model when the file has one. The worst cases of ``ehopt montecarlo`` are written in
this form, so they re-run to the same figures.
"""

from __future__ import annotations

import os

from ..params import PlantParams
from ..records import atomic_write_text, toml_dumps

__all__ = ["write_plant_file"]


def write_plant_file(path: str | os.PathLike, plant: PlantParams, nominal: PlantParams | None,
                     comment: str = "", rig=None) -> str:
    """Write ``[plant]``, ``[nominal]`` (if given) and ``[rig]`` (if given) atomically."""
    body = {"plant": plant.to_dict()}
    if nominal is not None:
        body["nominal"] = nominal.to_dict()
    if rig is not None:
        body["rig"] = rig.to_dict()
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    text = head + toml_dumps(body)
    atomic_write_text(path, text)
    return text


def rerun_command(controller: str, scenario: str, params_file: str, gains_file: str | None = None,
                  *, dt: float | None = None, duration: float | None = None) -> str:
    """The ``ehopt simulate`` line that re-runs a plant written by :func:`write_plant_file`."""
    cmd = f"ehopt simulate --controller {controller} --scenario {scenario} --params {params_file}"
    if gains_file:
        cmd += f" --gains {gains_file}"
    if dt is not None:
        cmd += f" --dt {dt!r}"
    if duration is not None:
        cmd += f" --duration {duration!r}"
    return cmd
