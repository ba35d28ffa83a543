"""The measurement-error model fitted to measured errors (cbc_estimation.noise_fit)."""

import numpy as np
import pytest

from cbc_estimation.noise_fit import (bias_model_r, error_figures, frame_correlated_r, gauss_markov_fit,
                                      has_bias_fit, scaled_r, white_r, window_long_run_variance)
from cbc_estimation.plkf import PLKFParams

P = PLKFParams()
DT = 1 / 30


def test_error_figures_measure_each_angles_bias_spread_and_correlation():
    """Azimuth errors with a 2 mrad bias, elevation errors first-order autoregressive with lag-1
    correlation 0.6, field-angle errors white: error_figures gives each its own mean, std and
    lag-1 autocorrelation, and R's levels follow (white_r, frame_correlated_r)."""
    rng = np.random.default_rng(3)
    errors = {}
    for j in range(30):
        el = 0.0
        for k in range(300):
            el = 0.6 * el + rng.normal(0.0, 1e-3 * np.sqrt(1 - 0.36))
            errors[(0, 1, j, k)] = (2e-3 + rng.normal(0.0, 1e-3), el, rng.normal(0.0, 3e-3))
    fit = error_figures(errors, DT, window=30)
    assert fit["azimuth_error_mean_rad"] == pytest.approx(2e-3, abs=1e-4)
    assert fit["azimuth_error_std_rad"] == pytest.approx(1e-3, rel=0.05)
    assert fit["elevation_error_std_rad"] == pytest.approx(1e-3, rel=0.05)
    assert fit["elevation_error_lag1_autocorrelation"] == pytest.approx(0.6, abs=0.05)
    assert abs(fit["azimuth_error_lag1_autocorrelation"]) < 0.05
    assert abs(fit["field_angle_error_lag1_autocorrelation"]) < 0.05
    # a 1-s window: the autoregressive elevation's long-run variance is (1 + 0.6) / (1 - 0.6) = 4 times
    # its variance; the white field angle keeps its own
    assert fit["elevation_error_long_run_variance_rad2"] == pytest.approx(4e-6, rel=0.3)
    assert fit["field_angle_error_long_run_variance_rad2"] == pytest.approx(9e-6, rel=0.3)
    assert has_bias_fit(fit)
    correlated = frame_correlated_r(P, fit)
    assert correlated.sigma_omega2 == pytest.approx(9e-6, rel=0.15)
    assert white_r(P, {**fit, "bearing_error_rms_rad": 2e-3}).sigma_mu2 == pytest.approx(2e-6)
    assert white_r(P, {**fit, "bearing_error_rms_rad": 2e-3}).sigma_omega2 == pytest.approx(
        fit["field_angle_error_std_rad"] ** 2)


def test_error_figures_of_no_errors_are_nan_not_an_exception():
    fit = error_figures({}, DT, window=30)
    assert np.isnan(fit["azimuth_error_mean_rad"]) and np.isnan(fit["field_angle_error_bias_variance_rad2"])
    assert not has_bias_fit(fit)


def test_scaled_r_scales_every_measurement_error_level():
    base = PLKFParams(sigma_mu2=2e-6, sigma_el2=0.0, sigma_omega2=3e-5, bias_sigma_mu2=1e-6,
                      bias_sigma_el2=4e-6, bias_sigma_omega2=5e-6)
    scaled = scaled_r(base, 2.5)
    assert scaled.sigma_mu2 == pytest.approx(5e-6) and scaled.sigma_omega2 == pytest.approx(7.5e-5)
    assert scaled.sigma_el2 == 0.0                     # 0 still means "the azimuth's level"
    assert (scaled.bias_sigma_mu2, scaled.bias_sigma_el2, scaled.bias_sigma_omega2) == pytest.approx(
        (2.5e-6, 1e-5, 1.25e-5))
    assert (scaled.sigma_p2, scaled.sigma_v2) == (base.sigma_p2, base.sigma_v2)


def test_frame_correlated_r_is_the_long_run_variance():
    """Independent errors keep their second moment; errors with lag-1 autocorrelation 0.5
    average out three times slower, so R triples."""
    fit = {"azimuth_error_std_rad": 3e-3, "azimuth_error_mean_rad": 4e-3, "azimuth_error_lag1_autocorrelation": 0.0,
           "elevation_error_std_rad": 1e-3, "elevation_error_mean_rad": 0.0, "elevation_error_lag1_autocorrelation": 0.5,
           "field_angle_error_std_rad": 2e-3, "field_angle_error_mean_rad": 0.0,
           "field_angle_error_lag1_autocorrelation": -0.2}
    r = frame_correlated_r(PLKFParams(), fit)
    assert r.sigma_mu2 == pytest.approx((25e-6 + 3 * 1e-6) / 2)
    assert r.sigma_omega2 == pytest.approx(4e-6)            # a negative correlation is not credited
    assert (r.sigma_p2, r.sigma_v2) == (PLKFParams().sigma_p2, PLKFParams().sigma_v2)


def test_window_long_run_variance_sees_a_bias_that_persists():
    """Independent errors keep their second moment at any window; a bias that one pair keeps
    for all its frames is not averaged away, so W * mean square of the W-frame means grows
    like W, as the detector's elevation errors do (issue 6 notes)."""
    rng = np.random.default_rng(0)
    white = {(0, 1, j, k): rng.normal(0.0, 1e-3, 3) for j in range(20) for k in range(600)}
    biased = {key: v + 1e-3 * (1 if key[2] % 2 else -1) for key, v in white.items()}
    for window in (1, 10, 60):
        assert window_long_run_variance(white, window) == pytest.approx(np.full(3, 1e-6), rel=0.25)
    assert window_long_run_variance(biased, 1) == pytest.approx(np.full(3, 2e-6), rel=0.1)
    assert window_long_run_variance(biased, 60) == pytest.approx(np.full(3, 61e-6), rel=0.25)
    # a gap ends a run: no window spans it, and a pair without W consecutive frames gives none
    gappy = {(0, 1, 2, k): np.ones(3) for k in list(range(5)) + list(range(6, 11))}
    assert np.isnan(window_long_run_variance(gappy, 6)).all()
    assert window_long_run_variance(gappy, 5) == pytest.approx(np.full(3, 5.0))


def test_gauss_markov_fit_splits_white_noise_from_a_slow_bias():
    """Errors = white noise (6e-6 rad^2) + a first-order Gauss-Markov bias (2e-6 rad^2, 3 s):
    the fit finds both levels and the time, and the rest white; white errors alone leave next
    to no bias.  A fast part that is not white (lag-1 autocorrelation 0.5) is found as such,
    and R counts it with its long-run variance."""
    rng = np.random.default_rng(1)
    decay = np.exp(-DT / 3.0)
    errors, white, fast = {}, {}, {}
    for j in range(40):
        b = rng.normal(0.0, np.sqrt(2e-6), 3)
        a = rng.normal(0.0, np.sqrt(6e-6), 3)
        for k in range(900):
            b = decay * b + rng.normal(0.0, np.sqrt(2e-6 * (1 - decay ** 2)), 3)
            n = rng.normal(0.0, np.sqrt(6e-6), 3)
            a = 0.5 * a + rng.normal(0.0, np.sqrt(6e-6 * (1 - 0.25)), 3)
            errors[(0, 1, j, k)], white[(0, 1, j, k)], fast[(0, 1, j, k)] = b + n, n, b + a
    fit = gauss_markov_fit(errors, DT)
    assert fit["second_moment_rad2"] == pytest.approx([8e-6] * 3, rel=0.1)
    assert fit["bias_variance_rad2"] == pytest.approx([2e-6] * 3, rel=0.3)
    assert fit["bias_time_s"] == pytest.approx([3.0] * 3, rel=0.4)
    assert all(0 <= rho < 0.05 for rho in fit["white_lag1_autocorrelation"])
    assert all(v < 0.05 * 6e-6 for v in gauss_markov_fit(white, DT)["bias_variance_rad2"])
    fast_fit = gauss_markov_fit(fast, DT)
    assert fast_fit["bias_variance_rad2"] == pytest.approx([2e-6] * 3, rel=0.3)
    assert fast_fit["white_lag1_autocorrelation"] == pytest.approx([0.5] * 3, abs=0.1)

    def measured(f: dict) -> dict:
        return {f"{part}_error_{key}": f[key][c] for c, part in enumerate(("azimuth", "elevation", "field_angle"))
                for key in ("second_moment_rad2", "bias_variance_rad2", "bias_time_s", "white_lag1_autocorrelation")}
    # R keeps the rest (white: its variance), the bias states the bias, one time for all parts
    r = bias_model_r(P, measured(fit))
    assert r.sigma_mu2 + r.bias_sigma_mu2 == pytest.approx(fit["second_moment_rad2"][0], rel=0.1)
    assert r.sigma_el2 + r.bias_sigma_el2 == pytest.approx(fit["second_moment_rad2"][1], rel=0.1)
    assert r.bias_time_s == pytest.approx(np.exp(np.mean(np.log(fit["bias_time_s"]))))
    # a fast part with correlation rho: R is its variance times (1 + rho) / (1 - rho), about 3
    r_fast = bias_model_r(P, measured(fast_fit))
    rho = fast_fit["white_lag1_autocorrelation"][2]
    assert r_fast.sigma_omega2 == pytest.approx((fast_fit["second_moment_rad2"][2] - r_fast.bias_sigma_omega2)
                                                * (1 + rho) / (1 - rho))
    assert r_fast.sigma_omega2 > 2 * (fast_fit["second_moment_rad2"][2] - r_fast.bias_sigma_omega2)


def test_lagged_pairs_take_every_element_but_the_last_as_the_series():
    """Keys of any length: (episode, i, j, box, step) pairs a box's frames with its own series."""
    from cbc_estimation.noise_fit import lagged_pairs
    keys = [(0, 1, 2, 0, 5), (0, 1, 2, 0, 6), (0, 1, 2, 1, 6), (0, 1, 2, 1, 8), (0, 1, 3, 0, 7)]
    lag1, lag2 = lagged_pairs(keys, [1, 2])
    assert lag1.tolist() == [[0, 1]]
    assert lag2.tolist() == [[2, 3]]


def test_bench_measurement_figures_score_a_robots_second_box():
    """A neighbour boxed twice in one frame (a torn robot on a seam) reaches the tracker twice:
    both boxes' errors count in the measurement figures, the second in a series of its own, so
    the first boxes' lag-1 pairs stay consecutive frames of the first box."""
    from cbc_estimation.bench import CENTER_DZ_M, Observation, Step, measurement_figures
    from cbc_estimation.labelled_errors import body_position
    from cbc_estimation.synthetic import true_field_angle

    pos, yaw = np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros(2)
    p = body_position(pos, yaw, 0, 1, CENTER_DZ_M)
    theta = float(true_field_angle(p, P.diameter_m))

    def box(azimuth_error_rad: float) -> tuple:
        az = np.arctan2(p[1], p[0]) + azimuth_error_rad
        el = np.arcsin(p[2] / np.linalg.norm(p))
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]), theta, 1

    errors_mrad = [[1.0], [2.0, 20.0], [3.0]]          # frame 1: the robot's second box is 20 mrad off
    steps = []
    for k, frame in enumerate(errors_mrad):
        observations = [Observation([box(1e-3 * e) for e in frame], np.array([1])), Observation([], np.array([], int))]
        steps.append(Step(k / 30, pos, yaw, np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2)), observations,
                          np.array([1, 1])))
    m = measurement_figures([steps])
    assert m["boxes"] == 4 and m["second_boxes"] == 1 and m["n"] == 4
    assert m["azimuth_error_mean_rad"] == pytest.approx(1e-3 * np.mean([1, 2, 20, 3]), abs=1e-7)
    d = 1e-3 * np.array([1, 2, 20, 3]) - m["azimuth_error_mean_rad"]
    lag1 = (d[0] * d[1] + d[1] * d[3]) / 2 / d.var()     # the first box's frames 0-1 and 1-2 only
    assert m["azimuth_error_lag1_autocorrelation"] == pytest.approx(lag1, rel=1e-4)
