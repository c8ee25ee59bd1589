"""Lazy package exports: a package's names resolved from their submodule on first use.

``import ehopt.cli`` runs ``ehopt/__init__.py`` first; if that imported the simulator, every
command (``ehopt --version`` included) would pay for CasADi and NumPy before parsing its command
line. The packages therefore name their public objects here and import them when asked::

    __getattr__, __dir__ = exports(__name__, {"Simulator": ".simulate", ...})

``from ehopt import Simulator`` and ``ehopt.Simulator`` work as before; a submodule
(``from ehopt import jit``) is imported as usual.
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["exports"]


def exports(package: str, table: dict[str, str]):
    """``__getattr__`` and ``__dir__`` for ``package``: attribute -> relative module name."""

    def __getattr__(name: str):
        try:
            module = table[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(module, package), name)
        setattr(sys.modules[package], name, value)  # resolved once
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
