"""A controller and its gains from the command line: ``--controller NAME`` and ``--gains FILE``.

Shared by every command that runs a controller (``simulate``, ``tune``, ``montecarlo``); it lives
here, below the commands, so that no command module imports another.
"""

from __future__ import annotations

from ..records import read_toml, table_error
from .base import get_controller
from .rbf import RBFLayout

__all__ = ["controller_and_gains"]


def controller_and_gains(name: str, gains_file: str | None):
    """The controller (with an RBF layout from the file's [rbf] table, if any) and its gains.

    Parameters
    ----------
    name : str
        Registered controller name (:func:`~ehopt.controllers.base.controller_names`).
    gains_file : str or None
        TOML file with a ``[gains]`` table (and ``[rbf]`` for the RBF laws); the controller's
        default gains when None.

    Raises
    ------
    InputError
        Unknown controller, unreadable file, unknown table or gain (one line naming it).
    """
    controller = get_controller(name)
    if gains_file is None:
        return controller, controller.default_gains()
    data = read_toml(gains_file, field="--gains")
    allowed = {"gains", "rbf"} if hasattr(controller, "layout") else {"gains"}
    for key in data:
        if key not in allowed:
            raise table_error(gains_file, key, allowed)
    if "rbf" in data:
        controller = type(controller)(layout=RBFLayout.from_dict(data["rbf"]))
    gains = controller.gains_type.from_dict(
        data.get("gains", {}), defaults=controller.default_gains()
    )
    return controller, gains
