"""Help texts, exit codes and argument plumbing shared by every ``ehopt`` subcommand.

A subcommand is added with :func:`add_subcommand`, which gives it a one-line description, an
example, its defaults in the option help (``(default: rk4)``) and its exit codes in the epilog::

    p = add_subcommand(sub, "tune", "tune PID gains on a scenario",
                       example="ehopt tune --scenario low-speed --out tuned",
                       exit_codes={0: "tuned", 1: "no gains met the target"})

:data:`COMMON_EXIT_CODES` (2 bad input, 130 interrupted) are appended to every list.
:func:`normalise_argv` lets negative numbers follow an option (``--dt -1e-4``), as
``--dt=-1e-4`` does. :func:`names_help` gives an option the names of a registry
(``pid | rbfsmeso | ...``) without importing it until help is shown: building the parser must
not import CasADi, so that ``ehopt --version`` and ``ehopt verify`` start fast.
"""

from __future__ import annotations

import argparse
import importlib
import textwrap

__all__ = [
    "COMMON_EXIT_CODES",
    "HelpFormatter",
    "add_subcommand",
    "exit_code_text",
    "names_help",
    "normalise_argv",
]

COMMON_EXIT_CODES = {
    2: "bad input (one line on stderr naming the option or field, the value and what is "
    "expected; nothing computed, nothing written)",
    130: "interrupted (Ctrl-C); no half-written file is left, previous results stay intact",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilog's layout and appends ``(default: X)`` to options that have one."""

    def _get_help_string(self, action):
        text = str(action.help) if action.help else ""  # a names_help is built here
        default = action.default
        if (
            "%(default)" not in text
            and "default" not in text
            and default not in (None, False, argparse.SUPPRESS)
            and action.option_strings
        ):
            text += " (default: %(default)s)"
        return text


class _LazyHelp:
    """Help text built when shown (argparse only calls ``bool``, ``strip`` and our formatter)."""

    def __init__(self, build):
        self._build = build

    def __str__(self) -> str:
        return self._build()

    def strip(self) -> str:
        return str(self).strip()


def lazy_help(build) -> _LazyHelp:
    """Help text from ``build()``, called only when ``--help`` is shown."""
    return _LazyHelp(build)


def names_help(module: str, attribute: str, suffix: str = "") -> _LazyHelp:
    """Help ``a | b | c`` + ``suffix`` from ``module.attribute``, imported only for ``--help``.

    Parameters
    ----------
    module : str
        Absolute module name, e.g. ``"ehopt.controllers"``.
    attribute : str
        A function of that module returning the names (``"controller_names"``) or a sequence
        of them (``"FORMATS"``).
    suffix : str
        Text after the names (``" or a scenario .toml file"``).
    """

    def build() -> str:
        names = getattr(importlib.import_module(module), attribute)
        names = names() if callable(names) else names
        return " | ".join(names) + suffix

    return _LazyHelp(build)


def exit_code_text(codes: dict[int, str]) -> str:
    """The ``exit codes:`` block of an epilog, common codes included."""
    merged = {**codes, **{k: v for k, v in COMMON_EXIT_CODES.items() if k not in codes}}
    lines = ["exit codes:"]
    for code in sorted(merged):
        lines += textwrap.wrap(merged[code], 78, initial_indent=f"  {code:<4} ",
                               subsequent_indent=" " * 7)
    return "\n".join(lines)


def add_subcommand(sub, name: str, summary: str, *, example: str, exit_codes: dict[int, str],
                   details: str = ""):
    """A subparser with a one-line description, an example and its exit codes.

    Parameters
    ----------
    sub
        The ``add_subparsers`` object.
    name : str
        Subcommand name.
    summary : str
        One line: what the command does (shown in ``ehopt --help`` and ``ehopt NAME --help``).
    example : str
        A command line that works from the repository root.
    exit_codes : dict of int to str
        The command's own exit codes (0 and 1 at least); 2 and 130 are added.
    details : str
        Optional further paragraph(s) of the description.
    """
    description = summary[0].upper() + summary[1:] + "." + (f"\n\n{details}" if details else "")
    epilog = f"example:\n  {example}\n\n{exit_code_text(exit_codes)}"
    return sub.add_parser(
        name,
        help=summary,
        description=description,
        epilog=epilog,
        formatter_class=HelpFormatter,
    )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def normalise_argv(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """Join ``--opt -1e-4`` into ``--opt=-1e-4`` for options that take a value.

    argparse only recognises plain negative numbers (``-3``, ``-0.5``) as values; with an
    exponent (``-1e-4``) it takes them for an option and fails with a different message.
    """
    takes_value = set()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
            elif action.option_strings and action.nargs is None:
                takes_value.update(action.option_strings)
    out: list[str] = []
    k = 0
    while k < len(argv):
        tok = argv[k]
        if (
            tok in takes_value
            and k + 1 < len(argv)
            and argv[k + 1].startswith("-")
            and _is_number(argv[k + 1])
        ):
            out.append(f"{tok}={argv[k + 1]}")
            k += 2
            continue
        out.append(tok)
        k += 1
    return out
