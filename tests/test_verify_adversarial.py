"""The adversarial family (session 5 red team, docs/verification.md rules 10 and 17): claims in
tests/claims/{false,true,refused}/adv-*.toml. The API path of each false and true claim is
checked by tests/test_verify.py (status exactly as expected) and the refused ones by
tests/test_verify_input.py; here the command line on the false ones, and what the claim files
cannot show (the e1 bound, the parser itself)."""

import json
from pathlib import Path

import casadi as ca
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import InputError
from ehopt.cli import main
from ehopt.verify.bounds import e1_bound, s1_bound
from ehopt.verify.check import verify_claim
from ehopt.verify.claims import claim_from_dict, load_claim
from ehopt.verify.expr import collecting, parse_expression

HERE = Path(__file__).parent
ADV_FALSE = sorted((HERE / "claims" / "false").glob("adv-*.toml"))
ADV_TRUE = sorted((HERE / "claims" / "true").glob("adv-*.toml"))
_EXIT = {"refuted": 1, "undecided": 3}


def test_family_size():
    assert len(ADV_FALSE) >= 25 and len(ADV_TRUE) >= 5
    assert len(list((HERE / "claims" / "refused").glob("adv-*.toml"))) >= 5


@pytest.mark.parametrize("path", ADV_FALSE, ids=[p.stem for p in ADV_FALSE])
def test_adversarial_claims_are_never_certified_by_the_command(path, capsys):
    """`ehopt verify FILE --json`: the status the claim expects (never certified), its exit code,
    and no traceback."""
    expect = load_claim(path).expect
    code = main(["verify", str(path), "--json", "--no-write", "--max-seconds", "20"])
    captured = capsys.readouterr()
    out = json.loads(captured.out.strip().splitlines()[-1])
    assert out["status"] != "certified", out
    assert out["status"] == expect and code == _EXIT[expect], out
    assert "Traceback" not in captured.err


def test_e1_bound_only_from_an_invariant_box():
    """A bound on |s1| <= 1e-9 is true on its box, but s1 leaves it (d1~ = 10 >> eta1 settles
    near 0.14 m/s): no ultimate bound (2.5e-6 m before). The proofs' bounds stay."""
    res = verify_claim(HERE / "claims" / "true" / "adv-step1-tiny-box.toml", "sound")
    assert res.status == "certified"
    assert s1_bound(res) is None and e1_bound(res) is None
    res = verify_claim(HERE / "claims" / "true" / "adv-step1-region-small.toml", "sound")
    assert res.status == "certified" and e1_bound(res) is None  # the same on a small region
    paper = verify_claim(HERE.parent / "proofs" / "step1-paper-eq25.toml", "sound")
    assert paper.status == "certified" and 0 < s1_bound(paper) < 1


@pytest.mark.parametrize("text", [
    "x + 1.7976931348623157e308*(1 + 1e-16)",  # an exact constant that rounds to inf
    "x*" + str(2**1024 - 2**970),  # an integer literal halfway between MAX and 2^1024
    "x - " + str(2**1024 - 2**970),
])
def test_constants_rounding_to_inf_are_input_errors(text):
    """float() of such a value raises OverflowError (it is below 2^1024): a traceback before."""
    x = ca.SX.sym("x")
    with pytest.raises(InputError):
        parse_expression(text, {"x": x})
    with collecting(), pytest.raises(InputError):
        parse_expression(text, {"x": x})


def test_bad_files_give_one_line_errors(tmp_path, capsys):
    """A duplicated key (TOML refuses it) and a claim name that is a path: exit 2, one line."""
    dup = tmp_path / "dup.toml"
    dup.write_text('[claim]\nsystem = "expression"\nlyapunov = "x^2"\nlyapunov = "x^4"\n'
                   '[dynamics]\nx = "-x"\n[states]\nx = [-1.0, 1.0]\n')
    assert main(["verify", str(dup), "--no-write"]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and "dup.toml" in err
    data = {"claim": {"system": "expression", "lyapunov": "x^2", "name": "a/../../b"},
            "states": {"x": [-1.0, 1.0]}, "dynamics": {"x": "-x"}}
    with pytest.raises(InputError, match="claim.name"):
        claim_from_dict(data)
    data["claim"]["name"] = "tune-step1-low-speed"  # the names ehopt tune gives stay valid
    assert claim_from_dict(data).name == "tune-step1-low-speed"


@settings(max_examples=300, deadline=None)
@given(st.integers(-1200, 1100), st.integers(1, 2**80))
def test_directed_float_encloses_every_exponent(e, m):
    """Rule 18: mpmath's to_float(rnd="f"/"c") rounds to nearest below the normal range (1e-400
    gave [0, 0]); directed_float is below / above the exact value everywhere, one double apart
    at most (or the largest double and inf beyond it)."""
    import math

    import mpmath

    from ehopt.verify.constants import directed_float

    with mpmath.workprec(256):
        x = mpmath.mpf(m) * mpmath.mpf(2) ** e
        lo, hi = directed_float(x._mpf_, False), directed_float(x._mpf_, True)
        assert mpmath.mpf(lo) <= x <= mpmath.mpf(hi)
        assert hi == lo or math.nextafter(lo, math.inf) == hi


def test_underflowing_constant_is_not_zero():
    """1e-400 is enclosed by [0, 5e-324], not the point 0 (adv-underflow-constant was certified)."""
    with collecting() as col:
        parse_expression("x + 1e-400", {"x": ca.SX.sym("x")})
    (c,) = col.constants
    assert c.lo == 0.0 and c.hi == 5e-324


def test_flush_to_zero_mode_certifies_nothing(tmp_path):
    """Rule 18: a shared library built with -ffast-math turns on flush-to-zero and
    denormals-are-zero for the whole process when it is loaded; adv-flush-to-zero was then
    certified. In a subprocess (the mode would stay on in this one): undecided, saying why."""
    import shutil
    import subprocess
    import sys

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build a -ffast-math library")
    (tmp_path / "fm.c").write_text("double twice(double x) { return 2.0 * x; }\n")
    lib = tmp_path / "fm.so"
    subprocess.run([cc, "-O2", "-ffast-math", "-shared", "-fPIC", str(tmp_path / "fm.c"), "-o",
                    str(lib)], check=True, capture_output=True)
    claim = HERE / "claims" / "false" / "adv-flush-to-zero.toml"
    code = ("import ctypes, numpy as np\n"
            f"ctypes.CDLL({str(lib)!r})\n"
            "assert not (np.array([5e-324]) > 0)[0], 'the library did not set FTZ/DAZ'\n"
            "from ehopt.verify.check import verify_claim\n"
            f"r = verify_claim({str(claim)!r}, 'sound')\n"
            "print(r.status, r.message)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.startswith("undecided") and "flushes subnormals" in out, out
