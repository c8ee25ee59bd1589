"""ehopt identify: the check of the covariance against the cost at the start.

A 2 s closed-loop rig log puts the valve's bandwidth and damping at another point of a flat
valley (about 261 Hz and 1.83 for 100 Hz and 0.7, the same lag 2 zeta / w) with standard
deviations of under 1 %: the cost at the start (the truth here) is a few units of chi^2 / 2
above the optimum's where the covariance predicts ~1e5. The warning must say so.
"""

from pathlib import Path

import numpy as np
import pytest

from ehopt.cli import main
from ehopt.identify.covariance import LOCAL_RATIO, Covariance
from ehopt.rig import load_params


def _cov(std):
    theta = np.diag(np.asarray(std, float) ** 2)
    return Covariance(theta, theta, np.zeros(len(std)), np.eye(len(std)), [], [])


FIELDS = ("a", "b")


def test_a_rise_like_the_covariance_predicts_is_trusted():
    cov = _cov([0.01, 0.02])
    theta = np.array([0.05, -0.02])  # 5 and 1 std (log); predicted rise 0.5 (25 + 1) = 13
    cov.check_start(theta, 11.0, FIELDS)
    assert cov.start_check["predicted_rise"] == pytest.approx(13.0)
    assert cov.start_check["trusted"] and not cov.warnings


def test_a_flat_cost_towards_the_start_is_reported():
    cov = _cov([0.01, 0.02])
    theta = np.array([0.05, -0.02])
    cov.check_start(theta, LOCAL_RATIO * 13.0 * 0.9, FIELDS)
    assert not cov.start_check["trusted"]
    (line,) = cov.warnings
    assert "not to be trusted" in line and "a (" in line and "b (" not in line
    # |start - value| / std in the field's unit: |1 - e^-0.05| / 0.01
    assert cov.start_check["start_sigmas"]["a"] == pytest.approx((1 - np.exp(-0.05)) / 0.01)


def test_a_start_cheaper_than_the_optimum_is_a_worse_minimum():
    cov = _cov([0.01, 0.02])
    cov.check_start(np.array([0.05, 0.0]), -2.0, FIELDS)
    assert "worse minimum" in cov.warnings[0]


def test_a_start_within_three_std_is_not_judged():
    cov = _cov([0.01, 0.02])
    cov.check_start(np.array([0.02, 0.0]), 0.0, FIELDS)  # 2 std: predicted 2 < 4.5
    assert cov.start_check["trusted"] and not cov.warnings


def test_short_rig_log_warns_and_the_flat_cost_study_shows_why(tmp_path):
    """A 2 s rig log (about 15 s): the nine-field fit lands far from the truth in reported std,
    the start check says so, and `studies/identify_flat_cost.py` (run here, so it cannot rot)
    shows the cost toward the truth rising far less than the covariance predicts."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    assert main(["simulate", "--params", "rig", "--scenario", "high-speed", "--controller",
                 "pid", "--duration", "2", "--out", str(out)]) == 0
    study = Path(__file__).resolve().parents[1] / "studies" / "identify_flat_cost.py"
    subprocess.run([sys.executable, str(study), str(out / "pid-high-speed.csv"),
                    str(tmp_path / "study")], check=True, capture_output=True)
    data = json.loads((tmp_path / "study" / "identify_flat_cost.json").read_text())
    est, truth = data["estimates"], load_params("rig").rig.valve_bandwidth
    # the failure being guarded: far from the truth in reported std
    assert abs(est["valve_bandwidth"]["value"] - truth) > 10 * est["valve_bandwidth"]["std"]
    check = data["start_check"]
    assert not check["trusted"] and check["rise"] < LOCAL_RATIO * check["predicted_rise"]
    text = " ".join(data["warnings"])
    assert "not to be trusted" in text and "valve_bandwidth" in text and "valve_damping" in text
    last = data["profile"][-1]  # all the way back to the start (the truth)
    assert last["t"] == 1.0 and last["rise"] < LOCAL_RATIO * last["predicted_rise"]
