"""Verification, issue 7 §1.2, §1.6, §3-§5: refused claims, bad input (never a traceback), folder
runs, certificates that stay put, files with the user's umask, regions of attraction."""

import json
import os
import re
import shutil
import stat
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehopt import InputError
from ehopt.cli import main
from ehopt.verify.check import TIMING_KEYS, confirm_violation, verify_claim
from ehopt.verify.claims import claim_from_dict, load_claim
from ehopt.verify.command import worst as _worst
from ehopt.verify.schema import CLAIM_KEYS, TABLES

HERE = Path(__file__).parent
CLAIMS = HERE / "claims"
REFUSED = sorted((CLAIMS / "refused").glob("*.toml"))
PROOFS = HERE.parent / "proofs"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


# -- §1.2 and §1.6: refused, with exit 2 and a line naming the file, the field and both names ---
@pytest.mark.parametrize("path", REFUSED, ids=[p.stem for p in REFUSED])
def test_refused_claims_exit_2_naming_file_and_field(path, capsys):
    field, needle = (s.strip() for s in path.read_text().splitlines()[0][len("# refused:"):]
                     .split("|"))
    assert main(["verify", str(path), "--no-write"]) == 2
    err = _one_error_line(capsys)
    assert str(path) in err and f"{field}: got" in err and needle in err, err
    assert not (path.parent / f"{path.stem}.cert.json").exists()


def test_refused_families_have_three_claims_each():
    stems = [p.stem for p in REFUSED]
    assert sum(s.startswith(("neighbourhood", "lyapunov", "level", "region", "step1"))
               for s in stems) >= 3
    assert sum(s.startswith("shadow") for s in stems) >= 3


# -- §3: every malformed claim gets exit 2 and one line: file, field, value, expectation --------
_EXPR = {"system": "expression", "lyapunov": "x^2", "level": 1e-3}
_OK = {"claim": _EXPR, "states": {"x": [-1.0, 1.0]}, "dynamics": {"x": "-x"}}
_STEP1 = {"claim": {"system": "step1", "lyapunov": "0.5*s1^2", "level": 1e-6},
          "states": {"s1": [-1.0, 1.0]}, "inputs": {"d1_tilde": [0.0, 0.0], "e3": [0.0, 0.0]}}
_BOUND = {"claim": {"system": "expression", "lyapunov": "x^2", "condition": "bound",
                    "rate": "1", "offset": "0"}, "states": {"x": [-1.0, 1.0]},
          "dynamics": {"x": "-x"}}


def _with(base, table, key, value):
    data = json.loads(json.dumps(base))
    data.setdefault(table, {})[key] = value
    return data


BAD = {  # name: (tables, field, value as printed, expectation)
    "constant-string": (_with(_OK, "constants", "k", "abc"), "constants.k", "'abc'", "finite"),
    "constant-nan": (_with(_OK, "constants", "k", "nan"), "constants.k", "nan", "finite"),
    "constant-inf": (_with(_OK, "constants", "k", "inf"), "constants.k", "inf", "finite"),
    "constant-bool": (_with(_OK, "constants", "k", True), "constants.k", "True", "finite"),
    "level-bool": (_with(_OK, "claim", "level", True), "claim.level", "True", ">= 0"),
    "level-huge-int": (_with(_OK, "claim", "level", 10**400), "claim.level", "1000",
                       "range of a double"),
    "state-huge-int": (_with(_OK, "states", "x", [-(10**400), 1]), "states.x", "-1000",
                       "range of a double"),
    "constant-huge-int": (_with(_OK, "constants", "k", 10**309), "constants.k", "1000",
                          "range of a double"),
    "gain-huge-int": (_with(_STEP1, "gains", "mu", 10**400), "gains.mu", "1000", "number"),
    "eliminate-number": (_with(_OK, "claim", "eliminate", 5), "claim.eliminate", "5", "list"),
    "eliminate-numbers": (_with(_OK, "claim", "eliminate", [1, 2]), "claim.eliminate", "[1, 2]",
                          "list"),
    "eliminate-empty": (_with(_OK, "claim", "eliminate", []), "claim.eliminate", "[]", "list"),
    "no-states": ({"claim": _EXPR, "dynamics": {}}, "[states]", "None", "at least one state"),
    "gains-for-expression": (_with(_OK, "gains", "mu", 1.0), "[gains]", "{'mu': 1.0}",
                             "no [gains] table"),
    "matrix-for-expression": (_with(_OK, "claim", "matrix", [[1.0]]), "claim.matrix", "[[1.0]]",
                              "no matrix"),
    "constants-for-controller": (_with(_STEP1, "constants", "k", 1.0), "[constants]",
                                 "{'k': 1.0}", "no [constants] table"),
    "dynamics-for-linear": ({"claim": {"system": "linear", "lyapunov": "x^2", "matrix": [[-1]]},
                             "states": {"x": [-1, 1]}, "dynamics": {"x": "-x"}}, "[dynamics]",
                            "{'x': '-x'}", "no [dynamics] table"),
    "controller-for-linear": ({"claim": {"system": "linear", "lyapunov": "x^2", "matrix": [[-1]],
                                         "controller": "rbfsmeso"}, "states": {"x": [-1, 1]}},
                              "claim.controller", "'rbfsmeso'", "no controller"),
    "budget-unknown-key": (_with(_OK, "budget", "max_box", 10), "budget.max_box", "10",
                           "max_boxes, max_seconds"),
    "max-boxes-fraction": (_with(_OK, "budget", "max_boxes", 1.5), "budget.max_boxes", "1.5",
                           "whole number"),
    "max-boxes-string": (_with(_OK, "budget", "max_boxes", "many"), "budget.max_boxes",
                         "'many'", "whole number"),
    "max-seconds-inf": (_with(_OK, "budget", "max_seconds", "inf"), "budget.max_seconds", "inf",
                        "finite"),
    "rate-infinite": (_with(_BOUND, "claim", "rate", "1e308*10"), "claim.rate", "'1e308*10'",
                      ("finite value", "double range")),
    "offset-nan": (_with(_BOUND, "claim", "offset", "sqrt(-1)"), "claim.offset", "'sqrt(-1)'",
                   ("finite value", "domain", "defined", "sqrt")),
    "rate-number-nan": (_with(_BOUND, "claim", "rate", "nan"), "claim.rate", "nan",
                        "finite number"),
    "v-of-no-state": (_with(_OK, "claim", "lyapunov", "2*pi"), "claim.lyapunov", "'2*pi'",
                      "depends on none"),
    "level-for-bound": (_with(_BOUND, "claim", "level", 1e-3), "claim.level", "0.001",
                        "only for 'decrease'"),
    "rate-for-decrease": (_with(_OK, "claim", "rate", "1"), "claim.rate", "'1'",
                          "only for 'bound'"),
    "region-negative": (_with(_OK, "claim", "region", -1.0), "claim.region", "-1.0", "> 0"),
    "region-with-eliminate": (_with(_with(_OK, "claim", "eliminate", ["x"]), "claim", "region",
                                    1.0), "claim.region", "1.0", "eliminate"),
    "state-name-not-identifier": (_with(_OK, "states", "x y", [0, 1]), "states.x y", "'x y'",
                                  "letters, digits"),
    "description-number": (_with(_OK, "claim", "description", 3), "claim.description", "3",
                           "a string"),
}


def _toml(data: dict) -> str:
    """TOML text of a claim; strings 'nan'/'inf' become the TOML floats nan/inf."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if v in ("nan", "inf"):
            return v
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + "}"
        return json.dumps(v)

    return "".join(f"[{t}]\n" + "".join(f'"{k}" = {value(v)}\n' for k, v in tab.items())
                   for t, tab in data.items())


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_exits_2_with_one_line(name, tmp_path, capsys):
    data, field, shown, expected = BAD[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(_toml(data))
    assert main(["verify", str(path), "--no-write", "--level", "sample"]) == 2
    err = _one_error_line(capsys)
    assert err.startswith(f"ehopt: {path}: {field}: got {shown}"), err
    alternatives = expected if isinstance(expected, tuple) else (expected,)
    assert "expected" in err and any(e in err for e in alternatives), err


def test_replay_with_an_infinite_jacobian_does_not_crash():
    """The violation is at x = 0, where d sqrt(x)/dx is infinite."""
    data = {"claim": {"system": "expression", "lyapunov": "x + 1 + y^2", "level": 0},
            "states": {"x": [0, 0], "y": [-1, 1]}, "dynamics": {"x": "sqrt(x) + 1", "y": "-y"}}
    res = verify_claim(claim_from_dict(data), "sound", max_seconds=5)
    assert res.status == "refuted" and res.counterexample["point"]["x"] == 0
    assert len(res.counterexample["replay"]["t"]) > 1


# hypothesis over random TOML structures: anything but an InputError is a bug
_names = st.sampled_from(["x", "y", "s1", "s2", "e1", "d", "w", "d1_tilde", "e3", "mu", "pi",
                          "k", "wf_tilde_0", "x y", ""])
_scalars = st.one_of(
    st.booleans(), st.integers(-3, 3), st.integers(2**1023, 2**1100).map(lambda v: -v),
    st.integers(2**1023, 2**1100), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6), st.sampled_from(["x^2", "-x", "s1^2/2", "sqrt(x)", "d", "1/0", "x+"]),
    st.datetimes(), st.dates(), st.times())
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(_names, inner, max_size=3), max_leaves=8)
_keys = st.one_of(st.sampled_from(sorted(CLAIM_KEYS)), st.text(max_size=5))
_claim = st.fixed_dictionaries(
    {"system": st.one_of(st.sampled_from(["expression", "expression", "linear", "step1"]),
                         _scalars)},
    optional={"lyapunov": st.one_of(st.sampled_from(["x^2", "x^2 + y^2", "0.5*s1^2", "d"]),
                                    _scalars),
              "condition": st.sampled_from(["decrease", "bound", "maybe"])}
).flatmap(lambda c: st.dictionaries(_keys, _values, max_size=3).map(lambda extra: {**extra, **c}))
_intervals = st.one_of(st.lists(st.floats(-2, 2), min_size=2, max_size=2).map(sorted), _values)
_tables = st.fixed_dictionaries({"claim": _claim}, optional={
    "states": st.dictionaries(_names, _intervals, max_size=3),
    "inputs": st.dictionaries(_names, _intervals, max_size=2),
    "dynamics": st.dictionaries(_names, st.one_of(st.sampled_from(["-x", "-y", "x*d"]), _values),
                                max_size=3),
    "constants": st.dictionaries(_names, _values, max_size=2),
    "budget": st.dictionaries(st.sampled_from(["max_boxes", "max_seconds", "other"]), _values,
                              max_size=2),
    "gains": st.dictionaries(_names, _values, max_size=2),
    **{t: _values for t in sorted(TABLES - {"claim", "states", "inputs", "dynamics",
                                            "constants", "budget", "gains"})},
})


_LINEAR = {"claim": {"system": "linear", "lyapunov": "x^2 + y^2", "level": 1e-3,
                     "matrix": [[-1, 1], [-1, -1]], "input_matrix": [[1], [0]]},
           "states": {"x": [-1, 1], "y": [-1, 1]}, "inputs": {"w": [-0.1, 0.1]}}
_REGION = _with(_with(_OK, "claim", "region", 0.5), "inputs", "d", [0, 0])
_BASES = [_OK, _BOUND, _STEP1, _LINEAR, _REGION]
_mutation = st.tuples(st.one_of(st.sampled_from(sorted(TABLES) + ["claim"] * 4),
                                st.text(max_size=4)),
                      st.one_of(st.integers(0, 9), st.sampled_from(sorted(CLAIM_KEYS)), _names,
                                st.sampled_from(["max_boxes", "max_seconds", "mu", "mass"])),
                      st.one_of(st.just("<delete>"), _values,
                                st.sampled_from([10**400, -(2**1024), [0, 10**309], [-1.0]])))


def _mutate(base: dict, mutations) -> dict:
    data = json.loads(json.dumps(base))
    for table, key, value in mutations:
        if isinstance(key, int):  # one of the keys the table has
            keys = list(data.get(table, {})) if isinstance(data.get(table), dict) else []
            key = keys[key % len(keys)] if keys else "x"
        if value == "<delete>":
            data.get(table, {}).pop(key, None) if isinstance(data.get(table), dict) else None
        elif isinstance(data.get(table), dict):
            data[table][key] = value
        else:
            data[table] = {key: value} if len(table) % 2 else value
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(_tables, st.builds(_mutate, st.sampled_from(_BASES),
                                    st.lists(_mutation, min_size=1, max_size=3))))
def test_claim_loader_fuzzed_raises_only_input_errors(data):
    """Random tables, and valid claims with one to three random changes."""
    try:
        claim_from_dict(data, name="fuzz").build()
    except InputError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=80))
def test_claim_files_of_random_text_raise_only_input_errors(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "claim.toml"
    path.write_text("[claim]\n" + text)
    try:
        load_claim(path).build()
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)


# -- folder runs: every file reported, the worst code -------------------------------------------
def test_folder_run_reports_every_file_and_exits_with_the_worst_code(tmp_path, capsys):
    folder = tmp_path / "claims"
    folder.mkdir()
    for name in ("cubic-stable", "quadratic-coupling"):
        shutil.copy(CLAIMS / "true" / f"{name}.toml", folder)
    (folder / "broken.toml").write_text(_toml(BAD["level-huge-int"][0]))
    assert main(["verify", str(folder)]) == 2
    out, err = capsys.readouterr()
    assert "cubic-stable: certified" in out and "quadratic-coupling: certified" in out
    assert f"{folder / 'broken.toml'}: claim.level: got 1000" in err
    assert "broken: bad input" in out and len(err.strip().splitlines()) == 1
    assert (folder / "cubic-stable.cert.json").exists()
    assert not (folder / "broken.cert.json").exists()
    # a claim that does not end as expected: 1 (worse than undecided, better than bad input)
    (folder / "broken.toml").unlink()
    text = (CLAIMS / "false" / "linear-saddle.toml").read_text()
    (folder / "linear-saddle.toml").write_text(  # a false claim that expects to be certified
        "\n".join(s for s in text.splitlines() if not s.startswith("expect")) + "\n")
    assert main(["verify", str(folder), "--json", "--no-write"]) == 1
    lines = [json.loads(s) for s in capsys.readouterr().out.strip().splitlines()]
    assert [r["claim"] for r in lines] == ["cubic-stable", "linear-saddle", "quadratic-coupling"]
    assert _worst([0, 3, 1]) == 1 and _worst([3, 0]) == 3 and _worst([1, 2, 3]) == 2


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    shutil.copy(CLAIMS / "true" / "cubic-stable.toml", tmp_path)
    (tmp_path / "cubic-stable.cert.json").mkdir()  # the certificate cannot be written there
    assert main(["verify", str(tmp_path / "cubic-stable.toml")]) == 2
    err = _one_error_line(capsys)
    assert "cubic-stable.cert.json: got 'not writable'" in err
    assert capsys.readouterr().out == ""  # nothing ran


# -- §4: certificates stay put, and are written with the user's umask -------------------------
def _keys_of(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield f"{prefix}{k}"
            yield from _keys_of(v, f"{prefix}{k}.")
    elif isinstance(obj, list):
        for v in obj:
            yield from _keys_of(v, prefix)


def test_certificates_are_byte_identical_across_runs_and_paths(tmp_path, monkeypatch):
    folder = tmp_path / "proofs"
    folder.mkdir()
    shutil.copy(PROOFS / "step1-paper-eq25.toml", folder)
    text = (CLAIMS / "false" / "linear-saddle.toml").read_text()
    lines = [s for s in text.splitlines() if not s.startswith("expect")]
    (folder / "linear-saddle.toml").write_text(  # a refutation, as it expects
        "\n".join(lines).replace("[claim]", '[claim]\nexpect = "refuted"') + "\n")
    assert main(["verify", str(folder)]) == 0
    certs = sorted(folder.glob("*.cert.json"))
    first = {p.name: p.read_bytes() for p in certs}
    stamps = {p.name: p.stat().st_mtime_ns for p in certs}
    monkeypatch.chdir(tmp_path)  # a relative path this time
    assert main(["verify", "proofs"]) == 0
    assert {p.name: p.read_bytes() for p in certs} == first
    assert {p.name: p.stat().st_mtime_ns for p in certs} == stamps  # not even rewritten
    for p in certs:
        cert = json.loads(p.read_text())
        keys = set(_keys_of(cert))
        timing = [k for k in keys if k.split(".")[-1] in TIMING_KEYS | {"created", "date"}]
        assert not timing, timing
        assert not re.search(r"\d s\b|\d{4}-\d\d-\d\d", cert["message"]), cert["message"]
        assert cert["claim"]["file"] == p.name.replace(".cert.json", ".toml")


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_files_are_written_with_the_umask(tmp_path, mask):
    from ehopt.records import atomic_write_text

    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "a.json", "{}\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o666 & ~mask


def test_certificates_are_written_with_the_umask(tmp_path):
    shutil.copy(CLAIMS / "true" / "cubic-stable.toml", tmp_path)
    old = os.umask(0o027)
    try:
        assert main(["verify", str(tmp_path / "cubic-stable.toml")]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "cubic-stable.cert.json").stat().st_mode) == 0o640


# -- §5: regions of attraction ---------------------------------------------------------------
def _vdp_exact(point: dict) -> tuple[Fraction, Fraction]:
    """V and V' of the reversed Van der Pol claim in exact rational arithmetic."""
    x1, x2 = Fraction(point["x1"]), Fraction(point["x2"])
    V = Fraction(3, 2) * x1**2 - x1 * x2 + x2**2
    f1, f2 = -x2, x1 + (x1**2 - 1) * x2
    return V, (3 * x1 - x2) * f1 + (2 * x2 - x1) * f2


def _vdp_true_level() -> float:
    """min V over {V' = 0, |x| >= 0.1}, by SLSQP from many starts (independent of ehopt)."""
    from scipy.optimize import minimize

    def V(x):
        return 1.5 * x[0] ** 2 - x[0] * x[1] + x[1] ** 2

    def Vd(x):
        return float(_vdp_exact({"x1": x[0], "x2": x[1]})[1])

    best = np.inf
    for a in np.linspace(0, 2 * np.pi, 24, endpoint=False):
        r = minimize(V, [1.5 * np.cos(a), 1.5 * np.sin(a)], method="SLSQP",
                     constraints=[{"type": "eq", "fun": Vd},
                                  {"type": "ineq", "fun": lambda x: x @ x - 1e-2}],
                     options={"ftol": 1e-14, "maxiter": 300})
        if r.success and abs(Vd(r.x)) < 1e-9:
            best = min(best, r.fun)
    return best


def test_too_large_region_is_refuted_with_an_exact_counterexample():
    res = verify_claim(CLAIMS / "false" / "vdp-region-too-large.toml", "sound")
    assert res.status == "refuted"
    V, Vdot = _vdp_exact(res.counterexample["point"])
    assert V <= Fraction(2.4) and Vdot >= 0 and V > Fraction(1, 100)
    z = np.array([res.counterexample["point"][n] for n in res.problem.names])
    assert confirm_violation(res.problem, z)
    # the same point is no counterexample for a region that leaves it out
    assert not confirm_violation(res.problem.with_region(float(V) * 0.99), z)


def test_maximize_region_brackets_the_true_level(capsys, tmp_path):
    path = tmp_path / "vdp.toml"
    shutil.copy(CLAIMS / "true" / "vdp-region.toml", path)
    assert main(["verify", str(path), "--maximize-region", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lo, hi = out["region_certified"], out["region_refuted"]
    true = _vdp_true_level()
    assert abs(true - 2.30448) < 1e-4  # the level quoted in the claims and docs/results.md
    assert lo <= true <= hi and (hi - lo) / true <= 0.02, (lo, true, hi)
    assert out["region_inside_box"] is True and out["region_vacuous"] is False
    V, Vdot = _vdp_exact(out["region_counterexample"]["point"])
    assert V <= Fraction(hi) and Vdot >= 0
    assert not path.with_name("vdp.cert.json").exists()  # no certificate for a search
    # the certified level, written into the claim, is certified
    path.write_text(path.read_text().replace("region = 2.2", f"region = {lo!r}"))
    assert verify_claim(path, "sound").status == "certified"


def test_region_inside_box_is_proven_below_the_faces_minimum_of_v():
    """On the box [-3, 3]^2, V's smallest value on a face is 7.5 (x2 = 3, x1 = 1)."""
    from ehopt.verify.region import inside_box

    problem = load_claim(CLAIMS / "true" / "vdp-region.toml").build()
    assert inside_box(problem, 7.49) and not inside_box(problem, 7.51)


def test_maximize_region_is_refused_on_folders_and_eliminated_claims(capsys, tmp_path):
    assert main(["verify", str(CLAIMS / "true"), "--maximize-region"]) == 2
    assert "--maximize-region: got" in _one_error_line(capsys)
    assert main(["verify", str(CLAIMS / "true" / "step2-derived-one-node.toml"),
                 "--maximize-region"]) == 2
    assert "a claim without eliminate" in _one_error_line(capsys)


def test_report_refuses_two_claims_of_one_name(tmp_path, capsys):
    proofs = tmp_path / "proofs"
    proofs.mkdir()
    for stem in ("a", "b"):
        (proofs / f"{stem}.toml").write_text(_toml(_with(_OK, "claim", "name", "same")))
    assert main(["report", "--proofs", str(proofs), "--out", str(tmp_path / "out")]) == 2
    assert "claim.name: got 'same', expected a name no other claim has" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_maximize_region_lowers_the_refuted_level_by_a_probe_counterexample(capsys):
    """x' = A x with a saddle: the refutation search and then probes find violations, and every
    reported refuted level carries an exactly confirmed counterexample."""
    path = CLAIMS / "false" / "linear-saddle.toml"
    code = main(["verify", str(path), "--maximize-region", "--json", "--max-seconds", "10"])
    assert code in (0, 3)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["region_refuted"] is not None
    problem = load_claim(path).build().with_region(out["region_refuted"])
    z = np.array([out["region_counterexample"]["point"][n] for n in problem.names])
    assert confirm_violation(problem, z)
    # the claim is false on every sublevel set larger than its neighbourhood (V <= 1e-6), and a
    # smaller one says nothing: no region is certified
    assert code == 3 and out["region_certified"] is None, out
    assert 1e-6 < out["region_refuted"] < 1.02e-6



def test_verify_json_and_certificates_never_hold_bare_nan(tmp_path, monkeypatch, capsys):
    """A non-finite figure (a condition of inf, a rate of NaN boxes/s) is written as null, in the
    --json line and in the certificate: other JSON parsers reject bare NaN/Infinity."""
    from ehopt.cli import main
    from ehopt.verify import check

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))

    original = check.VerificationResult.summary
    monkeypatch.setattr(check.VerificationResult, "summary",
                        lambda self: {**original(self), "boxes_per_s": float("nan")})
    original_cert = check.VerificationResult.certificate
    monkeypatch.setattr(check.VerificationResult, "certificate",
                        lambda self: {**original_cert(self), "worst": float("inf")})
    claim = tmp_path / "c.toml"
    claim.write_text('[claim]\nsystem = "expression"\nlyapunov = "x^2"\nlevel = 0.01\n'
                     '[dynamics]\nx = "-x"\n[states]\nx = [-1.0, 1.0]\n')
    assert main(["verify", str(claim), "--json"]) == 0
    assert strict(capsys.readouterr().out.strip().splitlines()[-1])["boxes_per_s"] is None
    assert strict(check.certificate_path(claim).read_text())["worst"] is None
