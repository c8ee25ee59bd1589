"""``ehopt verify``: one claim or a folder of claims, certificates, ``--maximize-region``.

Kept apart from :mod:`ehopt.cli` (which only declares the options) so the rules of a run live
with the verifier: every file is parsed, and its certificate path checked, before any work; in a
folder a bad file is reported (its error names the file) and the other claims still run; the exit
code is the worst of the files' (docs/verification.md, "Folder runs").
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import InputError
from ..outputs import dumps_json

__all__ = ["run_verify", "claim_code", "worst", "writable", "SEVERITY"]

SEVERITY = (0, 3, 1, 2)
"""Exit codes from best to worst: ended as expected, undecided, refuted / not as expected, bad
input. A folder's code is the worst of its files'."""


def claim_code(status: str, expect: str | None) -> int:
    """0 if a claim ended as its author expects (certified unless it says otherwise)."""
    if status == (expect or "certified"):
        return 0
    return 3 if status == "undecided" else 1


def worst(codes) -> int:
    """The worst of exit codes, in the order of :data:`SEVERITY` (0 for none)."""
    return max(codes, key=SEVERITY.index, default=0)


def writable(path: Path) -> None:
    """Refuse, before any work, an output file that cannot be written."""
    folder = path.parent
    while not folder.exists() and folder != folder.parent:  # created when written
        folder = folder.parent
    if path.is_dir() or not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(str(path), "not writable",
                         "a certificate path in a writable folder (or --no-write)")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def run_verify(args, claim_files) -> int:
    """Run ``ehopt verify`` with the parsed options ``args``; ``claim_files(path)`` lists files."""
    from ..progress import Progress
    from .check import LEVELS, certificate_path, verify_claim
    from .claims import load_claim

    if args.level not in LEVELS:
        raise InputError("--level", args.level, f"one of {', '.join(LEVELS)}")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise InputError("--max-seconds", args.max_seconds, "a number > 0 s")
    if not 0 < args.region_tol < 1:
        raise InputError("--region-tol", args.region_tol, "a relative tolerance in (0, 1)")
    folder = args.claims.is_dir()
    files = claim_files(args.claims)
    write = args.level == "sound" and not args.no_write and not args.maximize_region
    if args.maximize_region:
        if folder:
            raise InputError("--maximize-region", str(args.claims), "a single claim file")
        if args.level != "sound":
            raise InputError("--level", args.level, "sound with --maximize-region")
    loaded = []
    for f in files:
        try:
            claim = load_claim(f)
            if write:
                writable(certificate_path(f))
            loaded.append(claim)
        except InputError as exc:
            if not folder:
                raise
            loaded.append(exc)
    if args.maximize_region:
        return _maximize(loaded[0], args)
    codes = []
    for f, claim in zip(files, loaded):
        if not isinstance(claim, InputError):
            try:
                bar = Progress(claim.budget["max_boxes"], f"verify {claim.name}", enabled=True)
                res = verify_claim(claim, args.level, max_seconds=args.max_seconds,
                                   progress=lambda done, _, bar=bar: bar.update(done))
                bar.close()
            except InputError as exc:  # raised while building the claim (names the file)
                if not folder:
                    raise
                claim = exc
        if isinstance(claim, InputError):
            print(f"ehopt: {_one_line(claim)}", file=sys.stderr)
            if args.json:
                print(dumps_json({"claim": f.stem, "file": str(f), "status": "bad input",
                                  "message": _one_line(claim)}))
            else:
                print(f"{f.stem}: bad input - {_one_line(claim)}")
            codes.append(2)
            continue
        if write:
            res.write_certificate()
        codes.append(claim_code(res.status, claim.expect) if folder else res.exit_code)
        if args.json:
            print(dumps_json(res.summary()))
        else:
            wall = res.stats.get("wall_s")
            took = f" [{wall:.3g} s]" if wall is not None else ""
            print(f"{claim.name}: {res.status} ({res.level}) - {res.message}{took}")
    return worst(codes)


def _maximize(claim, args) -> int:
    from .region import maximize_region

    res = maximize_region(claim, rtol=args.region_tol,
                          max_seconds=args.max_seconds or claim.budget["max_seconds"])
    if args.json:
        print(dumps_json({"claim": claim.name, "hash": claim.hash, **res.summary()}))
    else:
        print(f"{claim.name}: region - {res.message} [{res.wall_s:.3g} s]")
    return res.exit_code
