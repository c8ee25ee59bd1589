"""The IPOPT iteration callback shared by `ehopt tune --method nlp` and `ehopt identify`."""

import casadi as ca
import pytest

from ehopt.nlpsol import IterationCallback


def test_iteration_callback_counts_iterations_and_passes_the_objective():
    x = ca.SX.sym("x", 2)
    seen = []
    cb = IterationCallback(lambda k, f: seen.append((k, f)), 2, 1, "cb_test")
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": (x[0] - 1) ** 2 + (x[1] - 2) ** 2,
                                      "g": x[0] + x[1]},
                       {"iteration_callback": cb, "ipopt.print_level": 0, "print_time": 0,
                        "ipopt.sb": "yes"})
    sol = solver(x0=[0, 0], lbg=-10, ubg=10)
    assert [k for k, _ in seen] == list(range(1, len(seen) + 1))
    assert seen[0][1] == pytest.approx(5.0)  # the objective at the start point
    assert seen[-1][1] == pytest.approx(float(sol["f"]), abs=1e-12)
    assert len(seen) == solver.stats()["iter_count"] + 1
