"""The README's short tour: every command parses, and the tour's steps fit together.

Cheap checks (no run): the commands are those of the command line, and the identification row
reads the log the simulation row writes (until 2026-12-21 the tour simulated the corrected law
on the ideal plant and identified from ``run/pid-high-speed.csv``, a file no tour step wrote,
with the rig's model).
"""

import re
import shlex
from pathlib import Path

from ehopt.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"


def _tour() -> dict[str, list[str]]:
    """capability -> argv of its tour command."""
    text = README.read_text()
    body = text[text.index("## A short tour"): text.index("## Headline results")]
    rows = {}
    for line in body.splitlines():
        m = re.match(r"\| ([a-z]+) \| `ehopt ([^`]+)` \|", line)
        if m:
            rows[m.group(1)] = shlex.split(m.group(2))
    return rows


def _option(argv: list[str], name: str) -> str | None:
    return argv[argv.index(name) + 1] if name in argv else None


def test_every_tour_command_parses():
    tour = _tour()
    assert {"simulation", "reproduction", "verification", "tuning", "robustness",
            "identification"} <= set(tour)
    parser = build_parser()
    for capability, argv in tour.items():
        args = parser.parse_args(argv)  # exits 2 on an unknown option
        assert callable(args.func), capability


def test_identification_reads_the_log_the_simulation_writes():
    tour = _tour()
    sim, ident = tour["simulation"], tour["identification"]
    stem = f"{_option(sim, '--controller')}-{_option(sim, '--scenario')}"
    log = Path(_option(sim, "--out")) / f"{stem}.csv"
    assert ident[1] == log.as_posix(), (ident, sim)
    assert _option(ident, "--params") == _option(sim, "--params")  # the same (rig) model
