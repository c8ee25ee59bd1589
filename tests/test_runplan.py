"""Run budgets, argument normalisation and standard JSON: rules and property tests."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import PlantParams, load_scenario
from ehopt.cli import build_parser
from ehopt.cli_help import normalise_argv
from ehopt.errors import InputError
from ehopt.outputs import dumps_json
from ehopt.runplan import DT_FLOOR_S, MAX_STEPS, check_scenario_fits, plan_run


def test_plan_counts_steps_samples_and_memory():
    plan = plan_run(dt=1e-4, duration=20.0, n_signals=20)
    assert plan.steps == 200_000 and plan.samples == 20_001 and plan.output_dt == pytest.approx(
        1e-3)
    assert plan.bytes_estimate == 20_001 * 21 * 24


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"dt": 5.0, "duration": 0.1}, "--dt: got 5.0, expected a step <= --duration = 0.1 s"),
        ({"dt": 1e-300, "duration": 1.0}, f"expected a step >= {DT_FLOOR_S:g} s"),
        ({"dt": float("nan"), "duration": 1.0}, "--dt: got nan, expected a finite number > 0"),
        ({"dt": 1e-4, "duration": -1.0}, "--duration: got -1.0"),
        ({"dt": 1e-4, "duration": 1e6}, f"at most {MAX_STEPS:.0e} steps"),
        ({"dt": 1e-3, "duration": 1e5}, "outputs within 2 GB"),
    ],
)
def test_plan_refuses_in_one_line(kwargs, needle):
    with pytest.raises(InputError) as info:
        plan_run(n_signals=20, **kwargs)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_force_runs_above_the_budget_and_large_runs_say_their_memory():
    notes = []
    plan = plan_run(dt=1e-4, duration=1e6, n_signals=20, force=True, note=notes.append)
    assert plan.steps == 10**10
    assert len(notes) == 1 and "estimated memory for the outputs" in notes[0] and "GB" in notes[0]
    quiet = []
    plan_run(dt=1e-4, duration=20.0, n_signals=80, note=quiet.append)
    assert quiet == []


def test_scenario_amplitude_beyond_the_stroke_is_an_input_error():
    plant = PlantParams()
    sc = load_scenario("low-speed")
    check_scenario_fits(plant, sc)
    with pytest.raises(InputError, match="scenario.amplitude: got 0.2, expected an amplitude "
                       "below the plant's stroke"):
        check_scenario_fits(plant, sc.replace(amplitude=0.2))


_NUMBERS = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(st.lists(st.sampled_from(["--dt", "--duration", "--out", "x", "-3", "-1e-4", "--json"]),
                max_size=6), _NUMBERS)
@settings(max_examples=60, deadline=None)
def test_negative_numbers_after_value_options_become_equals_form(tokens, number):
    parser = build_parser()
    text = repr(-abs(number)) if math.isfinite(number) else "-inf"
    argv = ["simulate", *tokens, "--dt", text]
    out = normalise_argv(argv, parser)
    assert out[-1] == f"--dt={text}"
    assert "".join(out).replace("=", "") == "".join(argv)  # nothing lost, nothing reordered


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | _NUMBERS | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                                 max_size=4),
    max_leaves=20,
)


@given(_JSON)
@settings(max_examples=100, deadline=None)
def test_json_is_standard_for_any_value(value):
    text = dumps_json(value)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in {text}"))

    def same(a, b):
        if isinstance(a, float) and not math.isfinite(a):
            return b is None
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == b

    assert same(value, json.loads(text))
