"""Plant models: the design model follows from the truth model; physical sanity."""

import casadi as ca
import numpy as np
import pytest

from ehopt import PlantParams, Simulator
from ehopt.plant import build_plant, signed_root


@pytest.fixture(scope="module")
def model():
    return build_plant()


def _random_states(rng, P, n):
    y = rng.uniform(-0.9, 0.9, n) * P.max_stroke
    v = rng.uniform(-0.3, 0.3, n)
    p1 = rng.uniform(P.return_pressure, P.supply_pressure, n)
    p2 = rng.uniform(P.return_pressure, P.supply_pressure, n)
    u = rng.uniform(-P.input_limit, P.input_limit, n)
    f = rng.uniform(-2e5, 2e5, n)
    return y, v, p1, p2, u, f


def test_design_model_follows_from_truth_model(model):
    """x2' = x3/m - f1 + d1 and x3' = g(u, x) u - f2 with x3 = A p_L, d1 = f/m, d2 = 0."""
    P = PlantParams()
    p = P.to_vector()
    rng = np.random.default_rng(0)
    n = 500
    y, v, p1, p2, u, f = _random_states(rng, P, n)
    xdot = np.asarray(model.truth.map(n)(np.vstack([y, v, p1, p2]), u, f, p))
    x3 = P.area * (p1 - p2)
    x2_dot = x3 / P.mass - np.asarray(model.f1.map(n)(v, p)).ravel() + f / P.mass
    x3_dot = (np.asarray(model.g.map(n)(u, y, p1, p2, p)).ravel() * u
              - np.asarray(model.f2.map(n)(y, v, x3, p)).ravel())
    np.testing.assert_allclose(xdot[1], x2_dot, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(P.area * (xdot[2] - xdot[3]), x3_dot, rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(x3_dot)))


def test_paper_printed_f2_misses_the_area_factor_on_leakage(model):
    P = PlantParams()
    p = P.to_vector()
    y, v, x3 = 0.0, 0.0, 1e5  # at rest under load only the leakage term remains
    ours = float(model.f2(y, v, x3, p))
    printed = float(model.paper_f2(y, v, x3, p))
    assert ours == pytest.approx(printed * P.area, rel=1e-12)
    assert abs(ours - printed) > 0.5 * abs(printed)


def test_no_flow_at_zero_input_and_equal_pressures(model):
    P = PlantParams()
    for y in (-0.05, 0.0, 0.07):
        for pm in (P.return_pressure, 1e7, P.supply_pressure):
            xdot = np.asarray(model.truth([y, 0.0, pm, pm], 0.0, 0.0, P.to_vector())).ravel()
            assert np.all(xdot == 0.0)


def test_valve_flow_direction_and_reverse_flow(model):
    P = PlantParams()
    p = P.to_vector()
    pm = 0.5 * (P.supply_pressure + P.return_pressure)
    xdot = np.asarray(model.truth([0, 0, pm, pm], 1.0, 0.0, p)).ravel()
    assert xdot[2] > 0 > xdot[3]  # u > 0 fills chamber 1 and drains chamber 2
    # above supply pressure the supply edge flows backwards instead of taking sqrt of a negative
    xdot = np.asarray(model.truth([0, 0, P.supply_pressure + 1e6, pm], 1.0, 0.0, p)).ravel()
    assert np.isfinite(xdot).all() and xdot[2] < 0


def test_signed_root_is_sqrt_away_from_zero_and_smooth_at_zero():
    dp = ca.SX.sym("dp")
    f = ca.Function("f", [dp], [signed_root(dp, 1e4), ca.jacobian(signed_root(dp, 1e4), dp)])
    for x in (1e6, 4e6, 2.5e7):
        val, _ = f(x)
        assert float(val) == pytest.approx(np.sqrt(x), rel=1e-4)
        assert float(f(-x)[0]) == pytest.approx(-np.sqrt(x), rel=1e-4)
    assert float(f(0.0)[1]) == pytest.approx(1 / np.sqrt(1e4))


@pytest.mark.parametrize("controller", ["pid", "rbfsmeso-corrected"])
def test_pressures_stay_within_supply_and_return_in_both_scenarios(controller, plant, scenarios):
    sim = Simulator(controller, dt=1e-4)
    gains = sim.loop.controller.default_gains()
    for sc in scenarios.values():
        res = sim.run(plant, gains, sc)
        assert res.ok, res.message
        for name in ("p1", "p2"):
            assert res[name].min() >= plant.return_pressure
            assert res[name].max() <= plant.supply_pressure


def test_derived_quantities():
    P = PlantParams()
    assert P.ku == pytest.approx(np.sqrt(2) * 0.61 * P.area_gradient / np.sqrt(850) * P.spool_gain)
    assert P.max_stroke == pytest.approx(0.124)
    assert 200 < P.hydraulic_frequency < 500
