"""Detections labelled against the truth (cbc_estimation.labelled_errors) and the fit-noise
command's parameters files (cbc_estimation.noise_cli); the whole command on a bag is in
tests/test_estimator_node.py."""

import numpy as np
import pytest
import yaml

from cbc_estimation.labelled_errors import LabelledErrors, TruthSeries, angle_errors, match_to_truth
from cbc_estimation.noise_cli import MEASUREMENT_PARAMETERS, fit_measurement_model, params_yaml
from cbc_estimation.plkf import PLKFParams
from cbc_estimation.synthetic import true_field_angle

D = 0.3


def unit(azimuth_rad: float, elevation_rad: float = 0.0) -> np.ndarray:
    return np.array([np.cos(elevation_rad) * np.cos(azimuth_rad), np.cos(elevation_rad) * np.sin(azimuth_rad),
                     np.sin(elevation_rad)])


def test_angle_errors_of_a_hand_made_detection():
    """A robot 2 m ahead at 0.1 m below the camera, measured 5 mrad to the left, 2 mrad high and with
    a field angle 3 mrad too wide."""
    p = np.array([2.0, 0.0, -0.1])
    true_el = np.arcsin(-0.1 / np.linalg.norm(p))
    theta = float(true_field_angle(p, D)) + 3e-3
    az, el, th = angle_errors(unit(5e-3, true_el + 2e-3), theta, p, D)
    assert az == pytest.approx(5e-3, abs=1e-9)
    assert el == pytest.approx(2e-3, abs=1e-9)
    assert th == pytest.approx(3e-3, abs=1e-9)
    # across the +-pi seam: a robot behind, measured just past it
    az, _, _ = angle_errors(unit(-np.pi + 1e-3), theta, np.array([-2.0, 1e-9, 0.0]), D)
    assert az == pytest.approx(1e-3, abs=1e-6)


def test_match_to_truth_assigns_optimally_and_gates_by_the_robots_width():
    """Two robots 2 m away, 0.1 rad apart (half-width 0.075 rad each); the detections come in
    the other order, and a third lies on no robot."""
    rel = np.array([np.r_[2 * unit(0.0)[:2], 0.0], np.r_[2 * unit(0.1)[:2], 0.0]])
    dets = np.array([unit(0.097), unit(0.004), unit(1.0)])
    matches = match_to_truth(dets, rel, D)
    assert [(k, m) for k, m, _ in matches] == [(0, 1), (1, 0)]
    assert matches[0][2] == pytest.approx(3e-3, abs=1e-9)
    # matching each detection in turn to its nearest robot would give the first (0.052) to robot
    # 1 (0.048 away) and leave the second 0.12 from robot 0, outside its gate; the assignment
    # gives each its own
    greedy_trap = np.array([unit(0.052), unit(0.12)])
    assert sorted((k, m) for k, m, _ in match_to_truth(greedy_trap, rel, D)) == [(0, 0), (1, 1)]
    # a box on no robot must not push a true detection off its robot: a robot at 0.1 rad, one at
    # 0.63, a detection 2 mrad from the first toward the second and a box at -2 rad.  The sum of
    # the angles is smaller (2.628 against 2.632 rad) with the box on the first robot and the
    # detection on the second, both outside their gates; only the detection's own pair is kept
    robots = np.array([np.r_[2 * unit(0.1)[:2], 0.0], np.r_[3.5 * unit(0.63)[:2], 0.0]])
    assert [(k, m) for k, m, _ in match_to_truth(np.array([unit(0.102), unit(-2.0)]), robots, D)] == [(0, 0)]
    # a detection beside a robot, outside its half-width (0.075 rad), is not its measurement
    assert match_to_truth(np.array([unit(-0.08)]), rel[:1], D) == []
    assert match_to_truth(np.array([unit(-0.08)]), rel[:1], D, gate_widths=1.2) != []
    assert match_to_truth(np.zeros((0, 3)), rel, D) == [] and match_to_truth(dets, np.zeros((0, 3)), D) == []


def test_truth_series_interpolates_between_messages_and_refuses_gaps():
    stamps = np.array([0, 100_000_000, 400_000_000], np.int64)
    pos = np.array([[[0.0, 0.0]], [[1.0, 2.0]], [[2.0, 2.0]]])
    yaw = np.array([[3.1], [-3.1], [-3.0]])            # the turn from 3.1 to -3.1 crosses the seam
    truth = TruthSeries(stamps, np.array([0]), pos, yaw, pos * 0.1, np.array([1]))
    p, y, v = truth.at(50_000_000, max_gap_s=0.15)
    assert p[0] == pytest.approx([0.5, 1.0]) and v[0] == pytest.approx([0.05, 0.1])
    assert abs(y[0]) == pytest.approx(np.pi, abs=1e-9)       # not 0: the shorter turn
    p, _, _ = truth.at(100_000_000, max_gap_s=0.15)
    assert p[0] == pytest.approx([1.0, 2.0])                   # a stamp of its own, any gap
    assert truth.at(250_000_000, max_gap_s=0.15) is None      # the messages around it are 0.3 s apart
    assert truth.at(250_000_000, max_gap_s=0.5) is not None
    assert truth.at(-1, max_gap_s=1.0) is None and truth.at(500_000_000, max_gap_s=1.0) is None


def test_fitted_models_become_estimator_parameters_files():
    """Errors of known levels: a 2 mrad azimuth bias, 1 mrad elevation, 4 mrad field angle, each
    white, over 20 pairs x 300 frames: the white model gets their mean squares, every file holds
    exactly the measurement-model parameters and PLKFParams takes them back."""
    rng = np.random.default_rng(5)
    labelled = LabelledErrors(frame_periods_s=[1 / 30] * 10)
    for j in range(20):
        for k in range(300):
            e = (2e-3 + rng.normal(0, 1e-3), rng.normal(0, 1e-3), rng.normal(0, 4e-3))
            labelled.errors[(0, 1, j, k)] = e
            labelled.bearing_angles_rad.append(float(np.hypot(e[0], e[1])))
    fit, models = fit_measurement_model(labelled, PLKFParams())
    assert set(models) == {"white", "frame_correlated", "bias_considered"}
    assert fit["long_run_window_frames"] == 60
    white = models["white"]
    assert white.sigma_mu2 == pytest.approx((5e-6 + 1e-6) / 2, rel=0.1)    # half the bearing's mean square
    assert white.sigma_omega2 == pytest.approx(16e-6, rel=0.1)
    assert models["bias_considered"].bias_consider and models["bias_considered"].has_bias
    for name, params in models.items():
        doc = yaml.safe_load(params_yaml(params, f"fitted: {name}\nsecond line"))
        values = doc["/**"]["ros__parameters"]
        assert tuple(values) == MEASUREMENT_PARAMETERS
        back = PLKFParams(**values).validate()
        assert back == params


def test_no_bias_model_without_long_enough_pairs():
    """Every pair seen for 3 frames only: no lag of the bias fit has enough pairs, so only the two
    white-noise models are fitted."""
    rng = np.random.default_rng(0)
    labelled = LabelledErrors(frame_periods_s=[1 / 30])
    for j in range(200):
        for k in range(3):
            labelled.errors[(0, 1, j, k)] = tuple(rng.normal(0, 1e-3, 3))
            labelled.bearing_angles_rad.append(1e-3)
    _, models = fit_measurement_model(labelled, PLKFParams())
    assert set(models) == {"white", "frame_correlated"}
