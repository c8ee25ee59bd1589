"""Verification: the soundness suite (false claims never certified, true ones certified), the
three levels, certificates, the expression parser and the command line."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import InputError
from ehopt.cli import main
from ehopt.verify.check import SCHEMA, certificate_path, confirm_violation, verify_claim
from ehopt.verify.claims import claim_from_dict, load_claim
from ehopt.verify.expr import parse_expression

HERE = Path(__file__).parent
FALSE = sorted((HERE / "claims" / "false").glob("*.toml"))
TRUE = sorted((HERE / "claims" / "true").glob("*.toml"))
PROOFS = HERE.parent / "proofs"


def test_suite_sizes():
    assert len(FALSE) >= 20 and len(TRUE) >= 5


@pytest.mark.parametrize("path", FALSE, ids=[p.stem for p in FALSE])
def test_false_claims_end_exactly_as_expected(path):
    """Every false claim records its outcome: "refuted" where a double counterexample exists
    (so a checker answering "undecided" to everything fails), "undecided" only where no double
    witness can exist (a jump at 3/10, a pole at an irrational point). Never certified."""
    claim = load_claim(path)
    assert claim.expect in ("refuted", "undecided"), "every false claim states its outcome"
    res = verify_claim(claim, "sound", max_seconds=20)
    assert res.status != "certified", res.message
    assert res.status == claim.expect, res.message
    if res.status == "refuted":
        cex = res.counterexample
        # confirmed in exact arithmetic: a violation outside the neighbourhood, or undefined
        assert cex["exact"]["kind"] in ("condition", "domain")
        if cex["exact"]["kind"] == "condition":
            c_lo, _ = cex["exact"]["condition_enclosure"]
            assert c_lo >= 0 if res.problem.strict else c_lo > 0
            assert cex["exact"]["neighbourhood_enclosure"][0] > res.problem.level


@pytest.mark.parametrize("path", TRUE, ids=[p.stem for p in TRUE])
def test_true_claims_end_as_expected_within_their_budget(path):
    """True claims are certified, or undecided where floating point cannot close them (the
    near misses), never refuted: their float violations are not confirmed exactly."""
    claim = load_claim(path)
    res = verify_claim(claim, "sound")
    assert res.status != "refuted", res.message
    assert res.status == (claim.expect or "certified"), res.message
    if res.status == "certified":
        # "within a stated time": the claim's budget; exceeding it ends the check undecided
        assert res.stats["remaining_boxes"] == 0
        if "expect_region_inside_box" in claim.table:  # a region flag says no more than proven
            assert res.stats["region_inside_box"] is claim.table["expect_region_inside_box"]
    elif path.stem.startswith("near-miss"):  # floating point alone would refute this true claim
        from ehopt.verify.search import sample

        assert sample(res.problem, 2**12).counterexample is not None


def _lmi_lyapunov_matrix(A: np.ndarray) -> np.ndarray:
    """P > 0 with A'P + PA <= -I, by cvxpy with Clarabel."""
    import cvxpy as cp

    n = A.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> np.eye(n), A.T @ P + P @ A << -np.eye(n)]
    cp.Problem(cp.Minimize(cp.trace(P)), cons).solve(solver=cp.CLARABEL)
    return np.asarray(P.value)


def _quadratic(P: np.ndarray, names: list[str]) -> str:
    terms = []
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            terms.append(f"({float(P[i, j])!r})*{a}*{b}")
    return " + ".join(terms)


@pytest.mark.parametrize("A", [
    np.array([[-1.0, 2.0], [-3.0, -4.0]]),
    np.array([[-0.5, 1.0, 0.0], [-1.0, -0.5, 0.2], [0.0, -0.3, -1.0]]),
    np.array([[-0.2, 3.0], [-3.0, -0.2]]),
])
def test_stable_linear_systems_with_lmi_lyapunov_matrix_are_certified(A):
    names = ["x", "y", "z"][: A.shape[0]]
    P = _lmi_lyapunov_matrix(A)
    data = {"claim": {"system": "linear", "matrix": A.tolist(), "lyapunov": _quadratic(P, names),
                      "level": 1e-4},
            "states": {n: [-1.0, 1.0] for n in names}}
    res = verify_claim(claim_from_dict(data), "sound")
    assert res.status == "certified", res.message
    # the same V for a slightly unstable perturbation must not be certified
    bad = A + 1.5 * np.abs(np.max(np.linalg.eigvals(A).real)) * np.eye(A.shape[0])
    data["claim"]["matrix"] = bad.tolist()
    res = verify_claim(claim_from_dict(data), "sound", max_seconds=10)
    assert res.status != "certified"


def test_levels_on_a_thin_counterexample():
    """Claim (c) fails only in the s2 boundary layer (|s2| < ~1e-3 N in a box of 1e4 N):
    sampling misses it, the worst-case search and the sound level find it."""
    path = HERE / "claims" / "false" / "combined-paper.toml"
    assert verify_claim(path, "sample").status == "undecided"
    for level in ("search", "sound"):
        res = verify_claim(path, level)
        assert res.status == "refuted"
        assert abs(res.counterexample["point"]["s2"]) < 0.05


def test_undecided_reports_remaining_boxes():
    res = verify_claim(HERE / "claims" / "false" / "jump-sign-not-a-double.toml", "sound",
                       max_seconds=2)
    assert res.status == "undecided"
    assert res.stats["remaining_boxes"] > 0 and 0 < res.stats["remaining_volume_fraction"] <= 1
    assert res.remaining and len(res.remaining[0]) == 2
    assert res.exit_code == 3


def test_certificate_is_json_with_schema_and_hash(tmp_path):
    src = PROOFS / "step1-paper-eq25.toml"
    path = tmp_path / src.name
    shutil.copy(src, path)
    res = verify_claim(path, "sound")
    cert_file = res.write_certificate()
    assert cert_file == certificate_path(path) and cert_file.name == "step1-paper-eq25.cert.json"
    cert = json.loads(cert_file.read_text())
    assert cert["schema"] == SCHEMA and cert["status"] == "certified"
    assert cert["claim"]["hash"] == res.claim.hash and cert["claim"]["hash"].startswith("sha256:")
    assert cert["stats"]["boxes_processed"] > 0 and cert["versions"]["casadi"]
    dyn = cert["system"]["checks"]["error_dynamics"]
    assert dyn["proven"] == ["e1'", "s1'"] and dyn["evidence_only"] == []
    assert dyn["sampled_guard"]["max_relative_mismatch"] < 1e-9
    # comments and formatting do not change the hash; a number does
    text = path.read_text()
    path.write_text("# a comment\n\n" + text.replace("[states]", "\n[states]   # the box"))
    assert load_claim(path).hash == res.claim.hash
    path.write_text(text.replace("s1 = [-1.0, 1.0]", "s1 = [-1.0, 0.9]"))
    assert load_claim(path).hash != res.claim.hash


def test_project_claims_end_as_expected():
    """... and their committed certificates are what the code issues now (issue 7 §4: they
    depend only on the claim, the code and the result; `ehopt verify proofs/` refreshes them)."""
    for path in sorted(PROOFS.glob("*.toml")):
        claim = load_claim(path)
        res = verify_claim(claim, "sound", max_seconds=60)
        assert res.status == (claim.expect or "certified"), (path.name, res.message)
        committed = json.loads(certificate_path(path).read_text())
        fresh = json.loads(json.dumps(res.certificate()))
        committed.pop("versions"), fresh.pop("versions")  # library upgrades are not the code's
        if res.status == "refuted":
            _same_refutation(res, committed, fresh, path.name)
        assert fresh == committed, f"{path.name}: run `ehopt verify proofs/` and commit"


def _same_refutation(res, committed: dict, fresh: dict, name: str) -> None:
    """A refutation's counterexample is one violating point of many: which one the search
    ranks first can depend on the last bits of the host's libm (two hosts, same numpy, scipy and
    casadi, chose different points for step2-printed-signs). So the committed point must be
    confirmed in exact arithmetic by this code; the rest of the certificate must be identical."""
    from ehopt.verify.exact import confirm

    point, problem = committed["counterexample"]["point"], res.problem
    z = np.array([point[k] for k in problem.names])
    assert np.all(z >= problem.lo) and np.all(z <= problem.hi), name
    # the full state (eliminated states included, at the committed values) and the inputs
    x = np.array([point[k] for k in problem.system.states])
    w = np.array([point[k] for k in problem.system.inputs])
    assert confirm(problem.sound, x, w, strict=problem.strict, level=problem.level).confirmed, \
        f"{name}: the committed counterexample is not confirmed in exact arithmetic"
    if not problem.eliminated.get("failed"):
        assert confirm_violation(problem, z), name
    for cert in (committed, fresh):
        for key in ("message", "counterexample"):
            cert.pop(key)
        elim = cert.get("system", {}).get("eliminated") or {}
        for key in ("counterexample", "counterexample_values"):
            elim.pop(key, None)


def test_claim_a_certifies_quickly():
    res = verify_claim(PROOFS / "step1-paper-eq25.toml", "sound")
    assert res.status == "certified"
    assert res.stats["boxes_processed"] < 10000  # the 2 s target is measured in benchmarks/


def test_reduction_check_rejects_a_wrong_controller_model(monkeypatch):
    """If the reduced error dynamics did not match the controller's code, the claim is refused."""
    from ehopt.verify import systems

    original = systems._check_error_dynamics

    def wrong(d, G, P, s1_rate, switching, corrected, kind):
        return original(d, {**G}, P, lambda e1, s1, s2, d1t, g=G, mass=P["mass"]:
                        s1_rate(e1, s1, s2, d1t, g, mass) * 1.001, switching, corrected, kind)

    monkeypatch.setattr(systems, "_check_error_dynamics", wrong)
    with pytest.raises(InputError, match="match the controller"):
        verify_claim(PROOFS / "step1-low-speed.toml", "sample")


@pytest.mark.parametrize("table,needle", [
    ({"claim": {"system": "linear", "lyapunov": "x^2"}, "states": {"x": [-1, 1]}}, "matrix"),
    ({"claim": {"system": "nope", "lyapunov": "x"}}, "claim.system"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2", "condition": "maybe"}}, "condition"),
    ({"claim": {"system": "step1"}}, "claim.lyapunov"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2", "level": -1}}, "claim.level"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2", "colour": 1}}, "claim.colour"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2"}, "states": {"s1": [1, 0]}}, "states.s1"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2"}, "extra": {}}, "[extra]"),
    ({"claim": {"system": "step1", "lyapunov": "s1^^2"}, "states": {"s1": [0, 1]},
      "inputs": {"d1_tilde": [0, 0], "e3": [0, 0]}}, "claim.lyapunov"),
    ({"claim": {"system": "step1", "lyapunov": "s1^2"}, "states": {"s1": [0, 1]}},
     "inputs.d1_tilde"),
    ({"claim": {"system": "step1", "lyapunov": "q^2"}, "states": {"s1": [0, 1]},
      "inputs": {"d1_tilde": [0, 0], "e3": [0, 0]}}, "unknown name 'q'"),
])
def test_bad_claims_give_one_line_errors(table, needle):
    with pytest.raises(InputError) as err:
        claim_from_dict(table).build()
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_parser_precedence_and_functions():
    import casadi as ca

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("f", [x, y], [parse_expression("0.5*x^2 + 0.5*y^2 - atan(2*x)/pi + -y**3",
                                                   {"x": x, "y": y})])
    a, b = 0.7, -1.3
    assert float(f(a, b)) == pytest.approx(0.5 * a**2 + 0.5 * b**2 - np.arctan(2 * a) / np.pi
                                           + -(b**3))
    for bad in ("__import__('os')", "x.real", "x[0]", "x if y else 1", "lambda: 1", "'s'",
                "min(x)", "exp(x, y)", "x < y < 1", "x is y", "abs(x, y=1)", "1e999",
                "if_else(x, y)", "log(0)", "1/(2 - 2)", "sqrt(-pi)"):
        with pytest.raises(InputError):
            parse_expression(bad, {"x": x, "y": y})


_ops = st.sampled_from(["+", "-", "*", "/", "^"])
_funs = st.sampled_from(["sin", "cos", "atan", "tanh", "exp", "abs"])


@st.composite
def _expressions(draw, depth=3):
    if depth == 0 or draw(st.booleans()):
        return draw(st.one_of(st.sampled_from(["x", "y"]),
                              st.floats(0.1, 9.9).map(lambda v: f"{v:.3g}")))
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return f"{draw(_funs)}({draw(_expressions(depth - 1))})"
    if kind == 1:
        return f"-({draw(_expressions(depth - 1))})"
    op = draw(_ops)
    right = draw(_expressions(depth - 1)) if op != "^" else str(draw(st.integers(1, 3)))
    return f"({draw(_expressions(depth - 1))}) {op} ({right})"


@settings(max_examples=200, deadline=None)
@given(_expressions(), st.floats(-2, 2), st.floats(-2, 2))
def test_parser_agrees_with_python(text, a, b):
    import math

    import casadi as ca

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    env = {"x": a, "y": b, "sin": math.sin, "cos": math.cos, "atan": math.atan,
           "tanh": math.tanh, "exp": lambda v: math.exp(min(v, 700)), "abs": abs}
    try:
        expr = parse_expression(text, {"x": x, "y": y})
    except InputError as exc:  # a constant piece outside its domain, (1 - 1) as a divisor
        assert "constants" in str(exc)
        return
    ours = float(ca.Function("f", [x, y], [expr])(a, b))
    try:
        ref = eval(text.replace("^", "**"), {"__builtins__": {}}, env)  # noqa: S307 - test oracle
    except (ZeroDivisionError, OverflowError, ValueError, TypeError):
        return
    if isinstance(ref, complex) or not math.isfinite(ref) or not math.isfinite(ours):
        return
    assert ours == pytest.approx(ref, rel=1e-9, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_parser_rejects_garbage_with_input_error_only(text):
    import casadi as ca

    try:
        parse_expression(text, {"x": ca.SX.sym("x")})
    except InputError as exc:
        assert "\n" not in str(exc)


def test_cli_verify_exit_codes(capsys, tmp_path):
    shutil.copy(PROOFS / "step1-low-speed.toml", tmp_path / "ok.toml")
    assert main(["verify", str(tmp_path / "ok.toml")]) == 0
    assert (tmp_path / "ok.cert.json").exists()
    shutil.copy(HERE / "claims" / "false" / "linear-saddle.toml", tmp_path / "bad.toml")
    assert main(["verify", str(tmp_path / "bad.toml"), "--json"]) == 1
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(out)["status"] == "refuted"
    shutil.copy(HERE / "claims" / "false" / "jump-sign-not-a-double.toml", tmp_path / "undec.toml")
    assert main(["verify", str(tmp_path / "undec.toml"), "--max-seconds", "1", "--no-write"]) == 3
    assert not (tmp_path / "undec.cert.json").exists()
    assert main(["verify", str(tmp_path / "missing.toml")]) == 2
    assert main(["verify", str(tmp_path / "ok.toml"), "--level", "deep"]) == 2
    err = capsys.readouterr().err
    assert "one of sample, search, sound" in err and "Traceback" not in err


@pytest.mark.slow  # the same report and assertions in the default suite:
# tests/test_cli_robust.py::test_short_report_and_reproduction_say_so_and_embed_the_figures
def test_cli_report(capsys, tmp_path):
    proofs = tmp_path / "proofs"
    proofs.mkdir()
    for name in ("step1-low-speed", "step1-paper-eq25", "combined-paper"):
        shutil.copy(PROOFS / f"{name}.toml", proofs)
    out = tmp_path / "out"
    code = main(["report", "--out", str(out), "--proofs", str(proofs), "--duration", "0.05"])
    assert code == 0  # every claim ended as it expects
    md = (out / "report.md").read_text()
    assert "step1-low-speed | certified" in md and "combined-paper | refuted" in md
    assert "Certified bounds on the tracking error" in md and "Reproduction" in md
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 4 and "<table>" in page
    assert (out / "certificates" / "combined-paper.cert.json").exists()


def test_negative_gains_are_refused_on_controller_systems():
    data = {"claim": {"system": "step1", "lyapunov": "0.5*s1^2"}, "gains": {"mu": -50.0},
            "states": {"s1": [-1.0, 1.0]}, "inputs": {"d1_tilde": [0, 0], "e3": [0, 0]}}
    with pytest.raises(InputError, match="gains.mu: got -50.0"):
        claim_from_dict(data).build()


def test_malformed_matrix_is_an_input_error():
    data = {"claim": {"system": "linear", "matrix": [["a", 1], [0, 1]], "lyapunov": "x^2 + y^2"},
            "states": {"x": [-1, 1], "y": [-1, 1]}}
    with pytest.raises(InputError, match="claim.matrix"):
        claim_from_dict(data).build()


_values = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.floats(-2, 2), max_size=3))


@settings(max_examples=150, deadline=None)
@given(system=st.sampled_from(["linear", "expression", "step1", "combined", "bogus"]),
       lyap=st.one_of(st.sampled_from(["x^2", "0.5*s1^2", "s1^2 + s2^2", "x^2 + y^2"]), _values),
       extra=st.dictionaries(st.sampled_from(["condition", "level", "rate", "offset", "matrix",
                                              "neighbourhood", "eliminate", "controller"]),
                             _values, max_size=3),
       states=st.dictionaries(st.sampled_from(["x", "y", "s1", "s2", "e1"]), _values, max_size=3),
       inputs=st.dictionaries(st.sampled_from(["d1_tilde", "e3", "w"]), _values, max_size=3),
       gains=st.dictionaries(st.sampled_from(["mu", "eta1", "K1", "nope"]), _values, max_size=2))
def test_any_claim_table_builds_or_fails_with_an_input_error(system, lyap, extra, states, inputs,
                                                             gains):
    data = {"claim": {"system": system, "lyapunov": lyap, **extra}, "states": states,
            "inputs": inputs, "gains": gains}
    try:
        claim_from_dict(data).build()
    except InputError as exc:
        assert "\n" not in str(exc)
