"""Issue 14 point 6: budgets that cover parsing, and the parser's limits
(docs/verification.md, "Parser limits")."""

import time
from fractions import Fraction
from pathlib import Path

import casadi as ca
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import InputError
from ehopt.cli import main
from ehopt.verify.check import verify_claim
from ehopt.verify.expr import MAX_EXPONENT, collecting, parse_expression

HERE = Path(__file__).parent
X = ca.SX.sym("x")


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9), st.integers(0, 99), st.integers(-10**9, 10**9), st.booleans())
def test_literals_are_exact_or_refused_quickly(d, frac, exp, upper):
    text = f"{d}.{frac:02d}{'E' if upper else 'e'}{exp}*x"
    start = time.perf_counter()
    try:
        with collecting() as col:
            parse_expression(text, {"x": X})
    except InputError as exc:
        assert abs(exp) > MAX_EXPONENT or exp > 300, exc  # refused, or beyond the doubles
    else:
        assert abs(exp) <= MAX_EXPONENT
        value = Fraction(f"{d}.{frac:02d}e{exp}")
        exact = [c.exact for c in col.constants]
        assert value in exact or float(value) in (0.0, 1.0, 2.0, 0.5)
    assert time.perf_counter() - start < 2.0


def test_huge_rational_folds_stay_sound_and_fast():
    def product(n, lit):
        return lit if n == 1 else f"({product(n // 2, lit)}*{product(n - n // 2, lit)})"

    start = time.perf_counter()
    with collecting() as col:
        parse_expression(f"({product(80, '1.7e300')}*{product(60, '1e-400')})*x + x", {"x": X})
    assert time.perf_counter() - start < 2.0
    # 1.7^80 e24000 e-24000 = 1.7^80, enclosed by the constant's interval (kept as an interval
    # where the exact rationals got too large, never rounded without a bound)
    target = Fraction(17, 10) ** 80
    assert any(c.lo <= target <= c.hi for c in col.constants)


def test_max_seconds_bounds_parsing_and_building():
    """A budget smaller than the building time ends the check undecided, saying where."""
    start = time.perf_counter()
    res = verify_claim(HERE / "claims" / "true" / "kink-max-of-quadratics.toml", "sound",
                       max_seconds=1e-4)
    assert res.status == "undecided" and "exhausted while" in res.message, res.message
    assert time.perf_counter() - start < 5.0


def test_cli_budget_exhausted_while_parsing_is_undecided(capsys):
    code = main(["verify", str(HERE / "claims" / "true" / "kink-max-of-quadratics.toml"),
                 "--no-write", "--max-seconds", "0.0001"])
    out = capsys.readouterr()
    assert code == 3 and "exhausted while" in out.out and "Traceback" not in out.err


@pytest.mark.parametrize("text,needle", [
    ("x" + "+x" * 10000, "at most 20000 characters"),
    ("-" * 210 + "x", "nested at most 200 levels"),
    ("sin(" * 210 + "x" + ")" * 210, "too many nested parentheses"),
    ("x*1e-401", "decimal exponent in [-400, 400]"),
    ("x*0." + "1" * 5000, "at most 4300 digits"),
])
def test_parser_limits_are_one_line_input_errors(text, needle):
    with pytest.raises(InputError, match=None) as info:
        parse_expression(text, {"x": X})
    assert needle in str(info.value) and "\n" not in str(info.value)
