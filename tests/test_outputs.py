"""ehopt.outputs: output-folder checks, atomic result sets, standard JSON, provenance, umask."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ehopt.errors import InputError
from ehopt.outputs import (
    MANIFEST,
    ResultFolder,
    check_output_dir,
    dumps_json,
    provenance,
    write_json,
)


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda d: d / "file.txt", "existing file"),
        (lambda d: d / "file.txt" / "sub", "is a file, not a folder"),
        (lambda d: "/proc/ehopt-out", "outside /proc"),
        (lambda d: "/sys/ehopt-out", "outside /sys"),
        (lambda d: "", "a folder path"),
    ],
)
def test_bad_output_dirs_are_one_line_input_errors(tmp_path, make, needle):
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(InputError) as info:
        check_output_dir(make(tmp_path), field="--out")
    msg = str(info.value)
    assert msg.startswith("--out: got ") and needle in msg and "\n" not in msg


def test_good_output_dirs_are_not_created_by_the_check(tmp_path):
    target = tmp_path / "a" / "b"
    assert check_output_dir(target) == target
    assert not (tmp_path / "a").exists()
    assert os.listdir(tmp_path) == []  # the probe leaves nothing behind


def test_result_sets_replace_their_own_files_and_keep_others(tmp_path):
    out = tmp_path / "res"
    with ResultFolder(out, "a") as tmp:
        (tmp / "a1.txt").write_text("1")
        (tmp / "shared.txt").write_text("a")
    (out / "user-notes.txt").write_text("mine")  # a file no set owns survives
    with ResultFolder(out, "b") as tmp:
        (tmp / "b1.txt").write_text("1")
    with ResultFolder(out, "a") as tmp:
        (tmp / "a2.txt").write_text("2")
    names = sorted(os.listdir(out))
    assert names == sorted([MANIFEST, "a2.txt", "b1.txt", "user-notes.txt"])
    sets = json.loads((out / MANIFEST).read_text())["sets"]
    assert sets == {"a": ["a2.txt"], "b": ["b1.txt"]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # no temporary folder left


def test_folders_with_user_files_are_updated_in_place_and_never_copied(tmp_path):
    out = tmp_path / "res"
    with ResultFolder(out, "a") as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "certificates").mkdir()
        (tmp / "certificates" / "c1.json").write_text("{}")
    swapped = out.stat().st_ino
    with ResultFolder(out, "a") as tmp:
        (tmp / "a.txt").write_text("2")
    assert out.stat().st_ino != swapped  # an ehopt-only folder is exchanged whole
    assert not (out / "certificates").exists()  # the set's old folder went with it
    (out / "mine").mkdir()
    (out / "mine" / "data.bin").write_bytes(b"x" * 10)
    mine, folder = (out / "mine").stat().st_ino, out.stat().st_ino
    with ResultFolder(out, "a") as tmp:
        (tmp / "a.txt").write_text("3")
        (tmp / "certificates").mkdir()
        (tmp / "certificates" / "c2.json").write_text("{}")
    with ResultFolder(out, "a") as tmp:  # a folder of the set replaced in place
        (tmp / "a.txt").write_text("4")
        (tmp / "certificates").mkdir()
        (tmp / "certificates" / "c3.json").write_text("{}")
    assert out.stat().st_ino == folder and (out / "mine").stat().st_ino == mine
    assert (out / "a.txt").read_text() == "4"
    assert sorted(p.name for p in (out / "certificates").iterdir()) == ["c3.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_interrupted_set_leaves_the_previous_one_intact(tmp_path):
    out = tmp_path / "res"
    with ResultFolder(out, "a") as tmp:
        (tmp / "x.npz").write_text("old")
        (tmp / "x.csv").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with ResultFolder(out, "a") as tmp:
            (tmp / "x.npz").write_text("new")
            raise KeyboardInterrupt
    assert (out / "x.npz").read_text() == "old" and (out / "x.csv").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_concurrent_sets_never_mix(tmp_path):
    """Two processes commit sets into one folder at once: both complete, nothing mixed."""
    script = textwrap.dedent(
        """
        import sys, time
        from ehopt.outputs import ResultFolder
        out, name = sys.argv[1], sys.argv[2]
        for k in range(8):
            with ResultFolder(out, name) as tmp:
                for i in range(5):
                    (tmp / f"{name}{i}.txt").write_text(str(k))
        """
    )
    out = tmp_path / "res"
    procs = [
        subprocess.Popen([sys.executable, "-c", script, str(out), n], env=os.environ.copy())
        for n in ("p", "q")
    ]
    assert all(p.wait(timeout=60) == 0 for p in procs)
    for name in ("p", "q"):
        values = {(out / f"{name}{i}.txt").read_text() for i in range(5)}
        assert values == {"7"}  # each set whole, from its last run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_files_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        with ResultFolder(tmp_path / "res", "a") as tmp:
            write_json(tmp / "s.json", {"a": 1})
        assert oct((tmp_path / "res" / "s.json").stat().st_mode & 0o777) == oct(0o640)
        assert oct((tmp_path / "res").stat().st_mode & 0o777) == oct(0o750)
    finally:
        os.umask(old)


def test_json_has_no_bare_nan_or_infinity():
    text = dumps_json(
        {"a": float("nan"), "b": [np.inf, -np.inf, np.float64(2.5)], "c": np.arange(2)}
    )
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, None, 2.5], "c": [0, 1]}


def test_provenance_records_versions_command_and_inputs():
    from ehopt import PlantParams, load_scenario
    from ehopt.controllers import get_controller

    rec = provenance(
        plant=PlantParams(),
        scenario=load_scenario("low-speed"),
        gains=get_controller("pid").default_gains(),
        controller="pid",
    )
    assert {"ehopt", "casadi", "numpy", "python"} <= set(rec["versions"])
    assert rec["plant"]["mass"] == PlantParams().mass
    assert rec["scenario"]["name"] == "low-speed" and "kp" in rec["gains"]
    assert isinstance(rec["command"], str)
    json.dumps(rec, allow_nan=False)
