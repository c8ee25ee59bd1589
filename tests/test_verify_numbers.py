"""Issue 14 point 4: one meaning for every number of a claim's tables, the double TOML reads
(docs/verification.md, "A claim"), and literals in expression strings exact decimals."""

from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from ehopt.verify.claims import claim_from_dict

X = 0.1  # fl(0.1) != 1/10: a field read as a decimal would show
EXACT = Fraction(X)


def _exact_values(problem) -> set:
    return {abs(c.exact) for c in problem.sound.constants if c.exact is not None}


def _expression(**claim):
    data = {"claim": {"system": "expression", "lyapunov": "x^2", **claim},
            "dynamics": {"x": "-x"}, "states": {"x": [-1.0, 1.0]}}
    return data


@pytest.mark.parametrize("key", ["rate", "offset"])
def test_rate_and_offset_numbers_are_doubles(key):
    p = claim_from_dict(_expression(condition="bound", **{key: X})).build()
    assert EXACT in _exact_values(p) and Fraction(1, 10) not in _exact_values(p)
    # as a string it is an expression: its literal is the exact decimal
    p = claim_from_dict(_expression(condition="bound", **{key: "0.1"})).build()
    assert Fraction(1, 10) in _exact_values(p) and EXACT not in _exact_values(p)


def test_constants_level_region_boxes_are_doubles():
    data = _expression(level=X, region=X + 1)
    data["constants"] = {"c": X}
    data["dynamics"] = {"x": "-c*x"}
    data["states"] = {"x": [-X, X]}
    data["inputs"] = {}
    p = claim_from_dict(data).build()
    assert EXACT in _exact_values(p)
    assert Fraction(p.level) == EXACT and Fraction(p.region) == Fraction(X + 1)
    assert Fraction(float(p.lo[0])) == -EXACT and Fraction(float(p.hi[0])) == EXACT


def test_matrix_entries_are_doubles():
    data = {"claim": {"system": "linear", "matrix": [[-X, 0.0], [0.0, -1.0]],
                      "input_matrix": [[X], [0.0]], "lyapunov": "x^2 + y^2"},
            "states": {"x": [-1.0, 1.0], "y": [-1.0, 1.0]}, "inputs": {"d": [0.0, 0.0]}}
    p = claim_from_dict(data).build()
    vals = set(_exact_values(p))
    f = ca.Function("f", [p.system.x, p.system.w], [p.system.f])
    J = np.asarray(ca.Function("J", [p.system.x, p.system.w],
                               [ca.jacobian(p.system.f, ca.vertcat(p.system.x, p.system.w))])(
        [0, 0], [0]))
    assert Fraction(float(J[0, 0])) == -EXACT and Fraction(float(J[0, 2])) == EXACT
    assert Fraction(1, 10) not in vals and f.n_in() == 2


@pytest.mark.parametrize("table,key", [("gains", "eta1"), ("plant", "mass")])
def test_gains_and_plant_parameters_are_doubles(table, key):
    data = {"claim": {"system": "step1", "controller": "rbfsmeso", "lyapunov": "0.5*s1^2",
                      "condition": "bound", "rate": "2*mu", "offset": "2*eta1/(pi*K1)"},
            "states": {"s1": [-1.0, 1.0]}, "inputs": {"d1_tilde": [-0.01, 0.01], "e3": [0.0, 0.0]},
            table: {key: 1000.1 if key == "mass" else 12.1}}
    p = claim_from_dict(data).build()
    v = p.system.names[key]
    assert isinstance(v, float) and Fraction(v) == Fraction(1000.1 if key == "mass" else 12.1)
