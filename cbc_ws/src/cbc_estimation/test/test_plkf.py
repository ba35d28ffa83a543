"""PLKF and track management."""

from copy import deepcopy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cbc_estimation.imm import IMMParams
from cbc_estimation.plkf import PLKF, PLKFParams, measurement_covariance, pseudo_measurement
from cbc_estimation.synthetic import noisy_detection, true_field_angle
from cbc_estimation.tracks import Detection, Tracker

P = PLKFParams()
DT = 1 / 30


def det(p, rng, params=P):
    g, th = noisy_detection(np.asarray(p, float), params, rng)
    return Detection(g, th)


def test_measurement_covariance_hand_computed():
    g = np.array([1.0, 0.0, 0.0])
    R = measurement_covariance(2.0, g, P)
    # theta = 2 asin(0.15 / 2) at rho = 2 m; drho/dtheta = rho / (2 tan(theta / 2))
    theta = 2 * np.arcsin(0.075)
    drho = 2.0 / (2 * np.tan(theta / 2))
    expected = 4.0 * 1e-6 * np.eye(3) + np.diag([drho ** 2 * 1e-4, 0, 0])
    assert np.allclose(R, expected)
    # small angles: the paper's R = |p|^2 (sigma_mu^2 I + sigma_omega^2 / theta^2 g g^T)
    paper = 4.0 * (1e-6 * np.eye(3) + np.diag([1e-4 / 0.15 ** 2, 0, 0]))
    assert np.allclose(R, paper, rtol=0.01)
    # rho = (l / 2) / sin(theta / 2): exactly 2 m for the angle a 0.3 m robot spans there
    assert np.allclose(pseudo_measurement(g, theta, 0.3), [2.0, 0, 0])
    # a bearing 45 deg up: the point at horizontal distance rho along it
    up = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    assert np.allclose(pseudo_measurement(up, theta, 0.3), [2.0, 0, 2.0])
    # a vertical level of its own (sigma_el^2) changes R's vertical entry only
    vertical = measurement_covariance(2.0, g, replace(P, sigma_el2=9e-6))
    assert np.allclose(vertical, expected + np.diag([0, 0, 4.0 * 8e-6]))


BIASED = PLKFParams(sigma_p2=1e-6, sigma_v2=1e-6, sigma_mu2=4e-6, sigma_omega2=2e-5, bias_sigma_mu2=4e-6,
                    bias_sigma_omega2=2e-5, bias_time_s=1e4)


def angles_to_pseudo_measurement(az: float, el: float, theta: float) -> np.ndarray:
    g = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return pseudo_measurement(g, theta, 0.3)


def test_bias_jacobian_is_the_pseudo_measurements_derivative_by_each_angle():
    """J's columns: how z moves per radian of azimuth, elevation and field angle (finite
    differences of z(az, el, theta)), here for a bearing 10 deg up."""
    from cbc_estimation.plkf import bias_jacobian
    az, el, theta = 0.7, 0.17, 2 * np.arcsin(0.075)
    z = angles_to_pseudo_measurement(az, el, theta)
    h = 1e-6
    numeric = np.column_stack([(angles_to_pseudo_measurement(az + h, el, theta) - z) / h,
                               (angles_to_pseudo_measurement(az, el + h, theta) - z) / h,
                               (angles_to_pseudo_measurement(az, el, theta + h) - z) / h])
    assert np.allclose(bias_jacobian(z, 0.3), numeric, rtol=1e-4, atol=1e-6)


def test_bias_states_start_from_one_measurement():
    """z = p + J beta + n: the first measurement fixes p + J beta to within R, p to within
    R + J Sigma J^T."""
    from cbc_estimation.plkf import angular_covariance, bias_jacobian, bias_variances, innovation, measurement_matrix
    assert P.state_dim == 6 and BIASED.state_dim == 9
    g, theta = np.array([0.8, 0.6, 0.0]), 2 * np.arcsin(0.075)
    f = PLKF(g, theta, BIASED)
    z = pseudo_measurement(g, theta, 0.3)
    R, J, Sigma = measurement_covariance(2.0, g, BIASED), bias_jacobian(z, 0.3), np.diag(bias_variances(BIASED))
    H = measurement_matrix(BIASED, z)
    assert np.allclose(H[:, 6:], J) and np.allclose(bias_variances(BIASED), [4e-6, 4e-6, 2e-5])
    assert np.allclose(H @ f.kf.P @ H.T, R) and np.allclose(f.covariance[:3, :3], R + J @ Sigma @ J.T)
    # the innovation written out is the H form's, on a state with a bias and cross terms
    rng = np.random.default_rng(0)
    x, A = rng.normal(size=9), rng.normal(size=(9, 9))
    y, S = innovation(x, A @ A.T, z, R, J)
    assert np.allclose(y, z - H @ x) and np.allclose(S, H @ A @ A.T @ H.T + R)
    with pytest.raises(ValueError, match="Jacobian"):
        innovation(x, A @ A.T, z, R)
    assert f.covariance.shape == (6, 6) and np.allclose(f.position, z) and np.allclose(f.kf.x[6:], 0)
    # J Sigma J^T has R's form with the bias levels, less the bearing's variance along the line
    # of sight (an angle error moves z across it only)
    along = g.reshape(3, 1) @ g.reshape(1, 3)
    assert np.allclose(J @ Sigma @ J.T + 4.0 * 4e-6 * along,
                       angular_covariance(2.0, g, 0.3, 4e-6, 0.0, 2e-5))
    with pytest.raises(Exception, match="bias_time_s"):
        replace(BIASED, bias_time_s=0.0).validate()


def biased_detection(p, rng, bias_az, bias_el, bias_theta):
    """A detection of p with white noise at BIASED's R levels plus the given angle biases (rad)."""
    az, el = np.arctan2(p[1], p[0]) + bias_az, np.arctan2(p[2], np.linalg.norm(p[:2])) + bias_el
    g = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    g_noisy, th = noisy_detection(g * np.linalg.norm(p), BIASED, rng)
    return Detection(g_noisy, th + bias_theta)


def test_bias_states_keep_a_filter_with_a_long_memory_consistent():
    """A static neighbour measured with a bias that each run draws anew and keeps: a filter
    that takes the whole error for white noise averages it down and grows overconfident;
    one with the bias states (the same total variance) stays consistent (Monte Carlo NEES)."""
    rng = np.random.default_rng(4)
    p_true = np.array([1.5, 0.4, -0.05])
    white_only = replace(BIASED, sigma_mu2=8e-6, sigma_omega2=4e-5, bias_sigma_mu2=0.0, bias_sigma_omega2=0.0)
    nees = {"white": [], "bias": []}
    for run in range(40):
        bias = rng.normal(0.0, np.sqrt([4e-6, 4e-6, 2e-5]))
        trackers = {"white": Tracker(white_only), "bias": Tracker(BIASED)}
        for k in range(300):
            d = biased_detection(p_true, rng, *bias)
            for tr in trackers.values():
                tr.step(k * DT, [d])
        for name, tr in trackers.items():
            assert len(tr.tracks) == 1
            f = tr.tracks[0].filter
            e = f.position - p_true
            nees[name].append(e @ np.linalg.solve(f.covariance[:3, :3], e))
    assert np.mean(nees["white"]) > 10                      # 3 dof: far overconfident
    assert 2.0 < np.mean(nees["bias"]) < 4.2                # 3 dof, 40 runs: band 2.3-3.8


def test_angle_biases_stay_along_their_axes_while_the_line_of_sight_turns():
    """A neighbour passing the observer at constant velocity (its bearing turns by 60 deg in
    6 s), measured with angle biases each run draws anew: the NEES across the line of sight
    (1 dof) stays in its Monte Carlo band.  A bias kept as a body-frame vector (the model
    before) carried the field angle's large radial variance across the turned line of sight
    and read 0.3-0.6 there on the detector's boxes (cbc bench plkf, per-axis NEES)."""
    from cbc_estimation.bench import axis_nees
    rng = np.random.default_rng(5)
    params = replace(BIASED, bias_consider=True)
    nees = []
    for run in range(40):
        bias = rng.normal(0.0, np.sqrt([4e-6, 4e-6, 2e-5]))
        tr = Tracker(params)
        for k in range(180):
            p_true = np.array([1.0, -0.6 + 0.2 * k * DT, -0.05])
            tr.step(k * DT, [biased_detection(p_true, rng, *bias)])
        assert len(tr.tracks) == 1
        f = tr.tracks[0].filter
        err = np.r_[f.position - p_true, f.velocity - [0.0, 0.2, 0.0]]
        nees.append(axis_nees(err, f.covariance, p_true)["plkf_nees_tangential"])
    assert 0.61 < np.mean(nees) < 1.48, np.mean(nees)      # chi-square(40) / 40, 95%


def test_schmidt_update_keeps_the_bias_at_zero_and_its_covariance():
    """The consider (Schmidt-Kalman) update: the gain's bias rows are 0, so b stays 0 and
    Cov(b) does not change; P is the Joseph form of that gain.  Without a bias the update is
    filterpy's."""
    from cbc_estimation.plkf import kalman_update, measurement_matrix
    consider = replace(BIASED, bias_consider=True)
    g, theta = np.array([0.8, 0.6, 0.0]), 2 * np.arcsin(0.075)
    f = PLKF(g, theta, consider)
    f.predict(DT)
    x0, P0 = f.kf.x.copy(), f.kf.P.copy()
    z, R = f.measurement_model(np.array([0.79, 0.61, 0.01]) / np.linalg.norm([0.79, 0.61, 0.01]), theta * 1.01)
    H = measurement_matrix(consider, f.position)      # J at the prior estimate
    y, S = f.correct(z, R)
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + R)
    K[6:] = 0
    I_KH = np.eye(9) - K @ H
    assert np.allclose(y, z - H @ x0[:, 0]) and np.allclose(S, H @ P0 @ H.T + R)
    assert np.allclose(f.kf.x[:, 0], x0[:, 0] + K @ y) and np.allclose(f.kf.x[6:], 0)
    assert np.allclose(f.kf.P, I_KH @ P0 @ I_KH.T + K @ R @ K.T) and np.allclose(f.kf.P[6:, 6:], P0[6:, 6:])
    # the 6-D filter's update is filterpy's own
    plain = PLKF(g, theta, P)
    reference = PLKF(g, theta, P)
    z6, R6 = plain.measurement_model(g, theta * 1.01)
    kalman_update(plain.kf, z6, R6, consider_bias=True)
    reference.kf.update(z6.reshape(3, 1), R=R6)
    assert np.allclose(plain.kf.x, reference.kf.x) and np.allclose(plain.kf.P, reference.kf.P)


def test_a_considered_bias_does_not_take_a_change_of_motion():
    """A neighbour at rest starts to move (white measurement noise, no bias at all): the IMM's
    steady mode holds p's motion stiff, so an estimated bias takes part of the change
    (|b| > 1 cm); a considered bias stays 0.  (Their errors here differ little; on the
    detector's boxes the estimated bias is what gives the larger position errors.)"""
    base = replace(P, sigma_mu2=4e-6, sigma_omega2=2e-5, bias_sigma_mu2=4e-6, bias_sigma_omega2=2e-5, bias_time_s=5.0)
    largest_bias = {}
    for name, params in (("estimate", base), ("consider", replace(base, bias_consider=True))):
        rng = np.random.default_rng(1)
        largest_bias[name] = []
        for _ in range(5):
            tr = Tracker(params, imm=IMMParams())
            biases = []
            for k in range(240):
                t = k * DT
                p_true = np.array([1.5, 0.4, -0.05]) + max(t - 4.0, 0.0) * np.array([0.15, 0.1, 0.0])
                tr.step(t, [det(p_true, rng, base)])
                assert len(tr.tracks) == 1
                biases.append(np.linalg.norm(tr.tracks[0].filter.measurement_bias_m))
            largest_bias[name].append(max(biases[120:]))
    assert max(largest_bias["consider"]) == 0.0 and min(largest_bias["estimate"]) > 0.01


def test_close_neighbour_is_not_biased():
    """At 0.5 m the paper's l / theta reads 7.7 mm short, about one noise std; the exact
    field-angle model leaves no bias that a static average can see."""
    rng = np.random.default_rng(3)
    p_true = np.array([0.4, 0.3, -0.05])
    tr = Tracker(PLKFParams(sigma_p2=1e-4, sigma_v2=1e-4))
    errors = []
    for k in range(600):
        tr.step(k * DT, [det(p_true, rng)])
        if k >= 100:
            errors.append(tr.tracks[0].filter.position - p_true)
    bias = np.mean(errors, axis=0)
    assert np.linalg.norm(bias) < 1.5e-3, bias


def test_measurement_model_rejects_impossible_angles():
    from cbc_estimation.plkf import MeasurementError, check_measurement
    with pytest.raises(MeasurementError, match="not below pi"):
        check_measurement(np.array([1.0, 0, 0]), np.pi)
    with pytest.raises(MeasurementError, match="vertical"):
        check_measurement(np.array([0.01, 0, 1.0]), 0.2)


def test_static_neighbour_converges():
    rng = np.random.default_rng(0)
    p_true = np.array([1.5, -0.6, -0.075])
    tr = Tracker(P)
    filt, raw = [], []
    for k in range(300):
        d = det(p_true, rng)
        tr.step(k * DT, [d])
        filt.append(np.linalg.norm(tr.tracks[0].filter.position - p_true))
        raw.append(np.linalg.norm(pseudo_measurement(d.bearing, d.field_angle_rad, 0.3) - p_true))
    assert len(tr.tracks) == 1 and tr.next_id == 1
    # With the paper's process noise the filter averages a few frames: its error is a
    # fraction of the single-frame triangulation error.
    assert np.mean(filt[100:]) < 0.6 * np.mean(raw[100:])
    assert np.mean(filt[100:]) < 0.04
    assert np.linalg.norm(tr.tracks[0].filter.velocity) < 0.1


def test_constant_velocity_neighbour_bounded_error():
    rng = np.random.default_rng(1)
    p0, v = np.array([2.5, 1.0, -0.075]), np.array([-0.15, -0.05, 0.0])
    tr = Tracker(P)
    errors = []
    for k in range(300):
        p = p0 + v * k * DT
        tr.step(k * DT, [det(p, rng)])
        errors.append(np.linalg.norm(tr.tracks[0].filter.position - p))
    assert len(tr.tracks) == 1
    assert max(errors[60:]) < 0.25 and np.mean(errors[60:]) < 0.06
    assert np.linalg.norm(tr.tracks[0].filter.velocity - v) < 0.06


def test_observer_rotation_is_taken_out():
    # A neighbour fixed in the world; the observer spins at 0.5 rad/s on the spot.
    rng = np.random.default_rng(2)
    world = np.array([1.2, 0.4])
    tr = Tracker(P)
    tr.set_odometry(np.zeros(2), 0.5)
    errors = []
    for k in range(300):
        yaw = 0.5 * k * DT
        c, s = np.cos(-yaw), np.sin(-yaw)
        p = np.array([c * world[0] - s * world[1], s * world[0] + c * world[1], -0.075])
        tr.step(k * DT, [det(p, rng)])
        errors.append(np.linalg.norm(tr.tracks[0].filter.position - p))
    assert len(tr.tracks) == 1
    assert np.mean(errors[100:]) < 0.04


def test_a_detection_from_an_older_camera_frame_is_turned_by_the_rotation_since():
    """Free-running cameras: the observer spins at 1.5 rad/s (the robots' limit) and sees one
    neighbour in each camera, whose frames are captured 0, 8, 16 and 24 ms after a period's
    start; the frame carries the newest stamp.  Each bearing is the one at its camera's capture
    time.  With the capture ages the estimates at the frame's stamp have no azimuth bias;
    without them, the neighbours of the older frames come out turned by the rotation since
    their capture, up to 1.5 rad/s x 24 ms = 36 mrad."""
    omega, period_s, phases_s = 1.5, 1 / 30, np.array([0.0, 0.008, 0.016, 0.024])
    world = [np.array([1.5, 0.0]), np.array([0.0, 1.5]), np.array([-1.5, 0.0]), np.array([0.0, -1.5])]

    def body(w, t_s):
        c, s = np.cos(-omega * t_s), np.sin(-omega * t_s)
        return np.array([c * w[0] - s * w[1], s * w[0] + c * w[1], -0.075])

    azimuth_bias_mrad = {}
    for use_ages in (True, False):
        rng = np.random.default_rng(6)
        tr = Tracker(P)
        tr.set_odometry(np.zeros(2), omega)
        errors = [[] for _ in world]
        for k in range(240):
            t_frame = k * period_s + phases_s[-1]
            dets = []
            for w, phase in zip(world, phases_s):
                g, th = noisy_detection(body(w, k * period_s + phase), P, rng)
                dets.append(Detection(g, th, capture_age_s=(phases_s[-1] - phase) if use_ages else 0.0))
            tr.step(t_frame, dets)
            for c, w in enumerate(world if k >= 90 else []):
                q = body(w, t_frame)
                p = min(tr.tracks, key=lambda track: np.linalg.norm(track.filter.position - q)).filter.position
                errors[c].append(np.angle(np.exp(1j * (np.arctan2(p[1], p[0]) - np.arctan2(q[1], q[0])))))
        assert len(tr.tracks) == 4 and tr.rejections.total == 0
        azimuth_bias_mrad[use_ages] = 1000 * np.mean(errors, axis=1)
    # measured: -0.1, 0.0, -0.1, 0.1 mrad with the ages; 35.9, 24.0, 11.9, 0.1 without
    assert np.abs(azimuth_bias_mrad[True]).max() < 2.0, azimuth_bias_mrad
    assert np.allclose(azimuth_bias_mrad[False], 1000 * omega * (phases_s[-1] - phases_s), atol=2.0), azimuth_bias_mrad


@pytest.mark.parametrize("imm", [None, IMMParams()], ids=["plkf", "imm"])
def test_a_detection_from_an_older_camera_frame_is_where_the_neighbour_was_then(imm):
    """A neighbour crosses the observer's line of sight 2 m away at 0.4 m/s (two robots at their
    0.2 m/s limit, head-on); its camera's frames are 25 ms older than the frame's stamp.  The
    measurement model puts the neighbour where it was at the capture (z = p - age v): the
    estimates at the frame's stamp lag no more than with fresh frames; taken at the stamp, the
    neighbour reads up to 0.4 m/s x 25 ms = 10 mm behind, across the line of sight."""
    age_s, v = 0.025, np.array([0.0, 0.4, 0.0])
    p0 = np.array([2.0, -1.2, -0.075])
    lag_mm = {}
    for capture_stamps in (True, False):
        rng = np.random.default_rng(11)
        tr = Tracker(P, imm=imm, capture_stamps=capture_stamps)
        lag, expected = [], []
        for k in range(180):
            t_frame = k * DT + age_s
            g, th = noisy_detection(p0 + v * k * DT, P, rng)          # seen at its capture, k DT
            tr.step(t_frame, [Detection(g, th, capture_age_s=age_s)])
            p = p0 + v * t_frame
            across = np.array([-p[1], p[0], 0.0]) / np.linalg.norm(p[:2])      # the way v crosses
            if k >= 60:
                lag.append((p - tr.tracks[0].filter.position) @ across)
                expected.append(age_s * v @ across)
        assert len(tr.tracks) == 1 and tr.rejections.total == 0
        lag_mm[capture_stamps] = 1000 * np.mean(lag)
    # measured: 0.2 mm (PLKF and IMM) with the capture age; 9.8 and 9.7 mm without (9.6 expected)
    assert abs(lag_mm[True]) < 1.5, lag_mm
    assert lag_mm[False] == pytest.approx(1000 * np.mean(expected), abs=1.5), lag_mm


def test_observer_driving_a_circle_keeps_a_standing_neighbour_standing():
    # The observer drives forward at 0.2 m/s while turning at 0.5 rad/s; the neighbour stands
    # still, so its velocity relative to the observer is -u in the body frame at every step,
    # also while the track coasts: the observer's own velocity must not turn with its frame.
    rng = np.random.default_rng(4)
    speed, omega = 0.2, 0.5
    world = np.array([1.0, 0.5])
    tr = Tracker(P, timeout_s=2.0)
    observer, yaw = np.zeros(2), 0.0
    vel_errors, coast_errors = [], []
    for k in range(90):
        c, s = np.cos(-yaw), np.sin(-yaw)
        d = world - observer
        p = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], -0.075])
        tr.set_odometry(np.array([speed, 0.0]), omega)
        tr.step(k * DT, [det(p, rng)] if k < 60 else [])        # the last second coasts
        f = tr.tracks[0].filter
        (vel_errors if k < 60 else coast_errors).append(np.linalg.norm(f.velocity[:2] - [-speed, 0.0]))
        observer = observer + DT * speed * np.array([np.cos(yaw), np.sin(yaw)])
        yaw += omega * DT
    assert len(tr.tracks) == 1
    # measured: 0.028, 0.009 and 0.024 (with the velocity turning with the frame: 0.061, 0.16, 0.12)
    assert np.mean(vel_errors[30:]) < 0.045 and max(coast_errors) < 0.03
    assert np.linalg.norm(tr.tracks[0].filter.position - p) < 0.06


def test_crossing_neighbours_keep_their_ids():
    rng = np.random.default_rng(3)
    tr = Tracker(P)
    ids_at_end = {}
    for k in range(240):
        t = k * DT
        a = np.array([2.0, -0.8 + 0.2 * t, -0.075])      # moves left
        b = np.array([1.4, 0.8 - 0.2 * t, -0.075])       # moves right, nearer: they cross in bearing
        tr.step(t, [det(a, rng), det(b, rng)] if k % 2 == 0 else [det(b, rng), det(a, rng)])
        if k == 5:
            start = {i: min(tr.tracks, key=lambda track: np.linalg.norm(track.filter.position - q)).track_id
                     for i, q in (("a", a), ("b", b))}
    for i, q in (("a", a), ("b", b)):
        ids_at_end[i] = min(tr.tracks, key=lambda track: np.linalg.norm(track.filter.position - q)).track_id
    assert ids_at_end == start and tr.next_id == 2


@pytest.mark.parametrize("bad", [
    Detection(np.array([1.0, 0, 0]), 0.0), Detection(np.array([1.0, 0, 0]), -0.1),
    Detection(np.array([np.nan, 0, 0]), 0.1), Detection(np.array([1.0, 0, 0]), np.inf),
    Detection(np.zeros(3), 0.1), Detection(np.array([1.0, 0, 0]), 3.2), Detection(np.array([0.0, 0, 1.0]), 0.1),
    Detection(np.array([1.0, 0, 0]), 0.1, capture_age_s=-0.01), Detection(np.array([1.0, 0, 0]), 0.1, 1.0, np.nan),
    Detection(np.array([1.0, 0, 0]), 0.1, capture_age_s=1.5)])      # older than the track timeout (1 s)
def test_bad_measurements_rejected_without_touching_filters(bad):
    rng = np.random.default_rng(4)
    tr = Tracker(P)
    for k in range(30):
        tr.step(k * DT, [det([1.0, 0.2, -0.075], rng)])
    before = (tr.tracks[0].filter.kf.x.copy(), tr.tracks[0].filter.kf.P.copy())
    tr.step(29 * DT, [bad])                  # same stamp: no prediction, only the bad detection
    assert tr.rejections.bad_measurement == 1 and len(tr.tracks) == 1
    assert np.array_equal(tr.tracks[0].filter.kf.x, before[0]) and np.array_equal(tr.tracks[0].filter.kf.P, before[1])


def test_backwards_stamp_and_long_gap():
    rng = np.random.default_rng(5)
    tr = Tracker(P, timeout_s=0.5)
    for k in range(10):
        tr.step(k * DT, [det([1.0, 0.0, -0.075], rng)])
    x = tr.tracks[0].filter.kf.x.copy()
    tr.step(0.1, [det([1.0, 0.0, -0.075], rng)])          # older than the last frame (0.3 s)
    assert tr.rejections.stale_frame == 1 and np.array_equal(tr.tracks[0].filter.kf.x, x)
    tr.step(5.0, [det([1.0, 0.0, -0.075], rng)])          # gap > timeout: old track gone, a new one born
    assert [t.track_id for t in tr.tracks] == [1]


def test_field_angle_of_robot():
    assert true_field_angle(np.array([1.0, 0.0, 0.0]), 0.3) == pytest.approx(2 * np.arcsin(0.15))


REPO = Path(__file__).resolve().parents[4]
DETECTOR = REPO / "models" / "detector_cpu.onnx"


def test_the_figures_do_not_depend_on_the_number_of_workers():
    # every (filter, episode) run in a worker process comes back in its place: the pooled
    # figures and the Monte Carlo cells are those of the same runs in this process
    from cbc_estimation import bench
    from cbc_estimation.parallel import workers
    records = {s: bench.record_episode(s, 2.0, bench.SyntheticCamera(P), 3.0) for s in (3, 4)}
    settings = [dict(params=P), dict(params=replace(P, sigma_p2=0.01), baselines=False, imm=IMMParams())]
    alone = bench.simulate_all(records, 3.0, settings)
    mc_alone = bench.monte_carlo_nees(P, list(records.values()), 3.0)
    with workers(2):
        side_by_side = bench.simulate_all(records, 3.0, settings)
        mc_side_by_side = bench.monte_carlo_nees(P, list(records.values()), 3.0)
    assert [dict(m) for m in side_by_side] == [dict(m) for m in alone] and alone[0]["plkf_pos"]
    assert alone[0]["plkf_pos"] != alone[1]["plkf_pos"]          # two settings, two runs: not one copied
    assert mc_side_by_side == mc_alone
    # ... and one setting over its episodes is simulate's pooled figure
    assert dict(bench.simulate(P, records, 3.0)) == dict(alone[0])


def test_jobs_must_be_at_least_one(tmp_path, capsys):
    from cbc_estimation import bench
    assert bench.main(["--jobs", "0", "--detector", "none", "--results", str(tmp_path)]) == 2
    assert "--jobs" in capsys.readouterr().err and not (tmp_path / "bench_plkf").exists()


def test_bench_writes_its_tables_and_figures(tmp_path):
    import json

    from cbc_estimation import bench
    assert bench.main(["--episodes", "1", "--duration", "2", "--mc-runs", "5", "--detector", str(DETECTOR),
                       "--results", str(tmp_path)]) == 0
    out = tmp_path / "bench_plkf"
    figures = json.loads((out / "bench_plkf.json").read_text())["figures"]
    parts = {"state (6-D)", "position (3-D)", "velocity (3-D)", "planar (x, y, vx, vy)"}
    assert set(figures["plkf"]["nees"]) == parts and set(figures["plkf_tuned"]["nees"]) == parts
    axes = figures["plkf"]["nees_axes"]
    assert {label: a["dof"] for label, a in axes.items()} == {"radial": 1, "tangential": 1, "vertical": 1,
                                                               "planar velocity": 2}
    assert all(a["track_ci_low"] <= a["average"] <= a["track_ci_high"] and a["average"] > 0 for a in axes.values())
    assert "PLKF consistency along single axes" in (out / "bench_plkf.md").read_text()
    assert 0 < figures["plkf_all"]["pos_mean_m"] < 0.5 and 0 < figures["plkf_tuned_all"]["pos_mean_m"] < 0.5
    # the tuned Q is the paper's times one scale, found on other seeds than the evaluation's
    tuning = figures["tuning"]
    assert len(tuning["tried"]) == 8 and 1e-4 <= tuning["scale"] <= 1.0 and tuning["seeds"] == [1000, 1001]
    assert figures["plkf_tuned"]["sigma_v2"] / figures["plkf_tuned"]["sigma_p2"] == pytest.approx(2.0)
    planar = figures["plkf_tuned"]["nees"]["planar (x, y, vx, vy)"]
    assert planar["track_ci_low"] < planar["average"] < planar["track_ci_high"]
    # one episode: no interval over episodes, so that test does not pass
    assert np.isnan(planar["episode_ci_low"]) and planar["dof_in_episode_ci"] == "no"
    # the measurement table finds the synthetic source's noise where the model puts it
    synth = figures["measurements"]
    assert synth["recall"] == 1.0 and synth["false_boxes"] == 0
    assert synth["bearing_error_rms_rad"] / np.sqrt(2) == pytest.approx(np.sqrt(P.sigma_mu2), rel=0.1)
    assert synth["field_angle_error_std_rad"] == pytest.approx(np.sqrt(P.sigma_omega2), rel=0.1)
    # ... without bias and independent from frame to frame, as R assumes
    for part in ("azimuth", "elevation", "field_angle"):
        assert abs(synth[f"{part}_error_mean_rad"]) < 0.1 * synth[f"{part}_error_std_rad"]
        assert abs(synth[f"{part}_error_lag1_autocorrelation"]) < 0.1
    # the detector's rows: the committed model on rendered frames, scored against the robot of each box
    det_fig = figures["detector"]
    assert det_fig["measurements"]["recall"] > 0.8 and det_fig["measurements"]["n"] > 100
    # the box's elevation is the robot centre's (before the near-rim correction: 20 mrad low on average),
    # its azimuth too (detector v4, its mirror augmentation one output cell off: 13.7 mrad)
    assert abs(det_fig["measurements"]["elevation_error_mean_rad"]) < 5e-3
    assert abs(det_fig["measurements"]["azimuth_error_mean_rad"]) < 3e-3
    assert det_fig["plkf_converged"]["n"] > 100 and 0 < det_fig["plkf_converged"]["pos_mean_m"] < 0.5
    # the converged samples in full view (none of a neighbour partly behind a nearer robot): a subset
    assert 0 < det_fig["plkf_converged_full_view"]["n"] <= det_fig["plkf_converged"]["n"]
    fitted = det_fig["plkf_fitted_r"]
    tuning_measured = det_fig["fitted_r_measurements"]
    assert fitted["sigma_mu2"] == pytest.approx(tuning_measured["bearing_error_rms_rad"] ** 2 / 2)
    assert fitted["sigma_omega2"] == pytest.approx(tuning_measured["field_angle_error_std_rad"] ** 2)
    assert fitted["sigma_mu2"] > 2 * P.sigma_mu2           # box centres: coarser bearings than the paper's R
    vertical = det_fig["plkf_imm_vertical_r"]
    assert vertical["sigma_el2"] == pytest.approx(tuning_measured["elevation_error_long_run_variance_rad2"])
    assert tuning_measured["long_run_window_frames"] == 60 and vertical["nees"]["position (3-D)"]["average"] > 0
    bias_states = det_fig["plkf_imm_bias_states"]
    expected = bench.bias_model_r(P, tuning_measured)
    assert bias_states["bias_sigma_omega2"] == pytest.approx(expected.bias_sigma_omega2)
    assert bias_states["sigma_omega2"] == pytest.approx(expected.sigma_omega2)
    assert bias_states["sigma_omega2"] + bias_states["bias_sigma_omega2"] >= tuning_measured[
        "field_angle_error_second_moment_rad2"]            # R counts the rest's correlation, never less
    assert bias_states["bias_time_s"] > 0 and bias_states["nees"]["planar (x, y, vx, vy)"]["average"] > 0
    considered = det_fig["plkf_imm_bias_considered"]
    assert considered["bias_consider"] and not bias_states["bias_consider"]
    assert all(considered[k] == bias_states[k] for k in ("sigma_mu2", "bias_sigma_mu2", "bias_time_s"))
    # the same filter with the IMM's switch rate bisected on the tuning episodes
    rate_tuned, rate_tuning = det_fig["plkf_imm_bias_considered_tuned_rate"], det_fig["switch_rate_tuning"]
    assert rate_tuning["seeds"] == [1000, 1001] and len(rate_tuning["tried"]) == 7
    assert 0.05 <= rate_tuned["imm"]["switch_rate_hz"] == rate_tuning["rate_hz"] <= 2.0
    # whether the search bracketed a planar NEES of 4 is recorded beside the rate
    planar = [t["planar_anees"] for t in rate_tuning["tried"]]
    assert rate_tuning["search_end"] == ("upper" if min(planar) >= 4 else "lower" if max(planar) < 4 else None)
    assert all(rate_tuned[k] == considered[k] for k in ("sigma_mu2", "bias_sigma_mu2", "bias_consider"))
    # ... and with its measurement variances scaled there for a position NEES of 3, the rate again
    r_tuned, r_tuning = det_fig["plkf_imm_bias_considered_tuned_r"], det_fig["r_scale_tuning"]
    assert r_tuning["seeds"] == [1000, 1001] and len(r_tuning["tried"]) == len(r_tuning["rate_tried"]) == 7
    assert 10 ** -0.5 <= r_tuning["scale"] <= 10.0 and r_tuned["imm"]["switch_rate_hz"] == r_tuning["rate_hz"]
    position = [t["position_anees"] for t in r_tuning["tried"]]
    assert r_tuning["search_end"] == ("upper" if min(position) >= 3 else "lower" if max(position) < 3 else None)
    for k in ("sigma_mu2", "sigma_el2", "sigma_omega2", "bias_sigma_mu2", "bias_sigma_el2", "bias_sigma_omega2"):
        assert r_tuned[k] == pytest.approx(considered[k] * r_tuning["scale"])
    assert r_tuned["bias_consider"] and r_tuned["bias_time_s"] == considered["bias_time_s"]
    correlated = det_fig["plkf_imm_correlated_r"]
    assert correlated["sigma_mu2"] == pytest.approx(bench.frame_correlated_r(P, tuning_measured).sigma_mu2)
    assert correlated["sigma_mu2"] > fitted["sigma_mu2"] and correlated["sigma_omega2"] > fitted["sigma_omega2"]
    for key in ("plkf_tuned", "plkf_imm"):
        mc = figures[key]["monte_carlo_nees"]["plkf_nees_planar"]["all"]
        assert mc["runs"] == 5 and mc["cells"] > 0 and mc["band_low"] < 4 < mc["band_high"]
        assert mc["share_in_band"] + mc["share_below"] + mc["share_above"] == pytest.approx(1.0)
    assert figures["plkf_imm"]["imm"]["modes"][0]["name"] == "steady"
    assert 0 < figures["detector"]["plkf_imm_fitted_r_all"]["pos_mean_m"] < 0.5
    assert figures["detector"]["plkf_imm_fitted_r"]["sigma_mu2"] == pytest.approx(fitted["sigma_mu2"])
    text = (out / "bench_plkf.md").read_text()
    assert "PLKF consistency (NEES)" in text and "| detector | PLKF (paper Q) | converged |" in text
    assert "Monte Carlo over independent episodes" in text and "| PLKF-IMM (3 modes) | planar" in text
    # every PLKF row says how many tracks its filter started and how many detections its gates
    # missed (the baselines keep no tracks)
    started, misses = figures["plkf"]["tracks_started"], figures["plkf"]["gate_misses"]
    assert started > 0 and misses >= 0 and "| tracks started | gate misses |" in text
    assert [line for line in text.splitlines() if line.startswith("| synthetic | PLKF (paper Q) | all |")][0].rstrip(
        " |").endswith(f"| {started} | {misses}")
    assert (out / "position_error.png").exists()


def test_monte_carlo_nees_finds_a_filter_too_cautious_about_its_measurements():
    """Bar-Shalom's test over independent episodes: with R as the noise really is, the
    position NEES averaged over the runs lies in its band in most cells; with R four times
    too large, it lies below it in most."""

    from cbc_estimation import bench
    runs = bench.monte_carlo_episodes(0, 10, 3.0, P, 3.0)
    assert len(runs) == 10 and runs[0][0].pos.tolist() != runs[1][0].pos.tolist()     # independent truths
    assert [s.group.tolist() for s in (runs[0][0], runs[1][0])] == [[1, 1, 1, 2, 2]] * 2  # the same roles
    right = bench.monte_carlo_nees(P, runs, 3.0)["plkf_nees_pos"]
    cautious = bench.monte_carlo_nees(replace(P, sigma_mu2=4 * P.sigma_mu2, sigma_omega2=4 * P.sigma_omega2),
                                      runs, 3.0)["plkf_nees_pos"]
    assert right["all"]["cells"] > 100 and right["all"]["share_in_band"] > 0.8
    assert right["all"]["cells"] == right["group I"]["cells"] + right["group II"]["cells"]
    assert cautious["all"]["share_below"] > 0.5 and cautious["all"]["average"] < right["all"]["average"]


def test_monte_carlo_runs_must_draw_the_truth_anew():
    """Why monte_carlo_nees wants independent episodes: a PLKF on a neighbour whose motion is
    exactly its own model (white-noise velocity of the filter's Q) is consistent, and passes
    the per-step test when every run draws its own motion; with one motion measured again in
    every run, the velocity error that motion causes is the same in every run, and the test
    fails it."""
    from scipy.stats import chi2
    params = PLKFParams(sigma_p2=1e-6, sigma_v2=2e-3)
    runs, steps = 30, 90
    rng = np.random.default_rng(5)

    def motion(rng):
        x, path = np.array([1.5, 0.3, -0.075, 0.0, 0.0, 0.0]), []
        for _ in range(steps):
            path.append(x.copy())
            x[:3] += DT * x[3:]
            x[3:5] += rng.normal(0.0, np.sqrt(params.sigma_v2 * DT), 2)
            x[:2] += rng.normal(0.0, np.sqrt(params.sigma_p2 * DT), 2)
        return path

    def planar_nees(path, rng):
        f, out = None, []
        for x in path:
            g, th = noisy_detection(x[:3], params, rng)
            if f is None:
                f = PLKF(g, th, params)
            else:
                f.predict(DT)
                f.update(g, th)
            e = np.r_[f.position - x[:3], f.velocity - x[3:]][[0, 1, 3, 4]]
            out.append(e @ np.linalg.solve(f.covariance[np.ix_([0, 1, 3, 4], [0, 1, 3, 4])], e))
        return np.asarray(out[30:])           # past the first second

    lo, hi = chi2.ppf(0.025, 4 * runs) / runs, chi2.ppf(0.975, 4 * runs) / runs
    one_truth = motion(rng)
    anew = np.mean([planar_nees(motion(rng), rng) for _ in range(runs)], axis=0)
    again = np.mean([planar_nees(one_truth, rng) for _ in range(runs)], axis=0)
    assert np.mean((anew >= lo) & (anew <= hi)) > 0.85
    assert np.mean((again >= lo) & (again <= hi)) < 0.6           # measured: 0.95 and 0.35


def test_imm_of_identical_modes_is_the_plkf():
    from cbc_estimation.imm import IMMPLKF, IMMParams, MotionMode
    same = IMMParams((MotionMode("a", P.sigma_p2, P.sigma_v2), MotionMode("b", P.sigma_p2, P.sigma_v2)))
    rng = np.random.default_rng(6)
    g, th = noisy_detection(np.array([1.5, 0.3, -0.075]), P, rng)
    single, imm = PLKF(g, th, P), IMMPLKF(g, th, P, same)
    for k in range(60):
        for f in (single, imm):
            f.predict(DT, 0.01, np.array([0.1, 0.0, 0.0]), np.array([0.12, 0.02, 0.0]))
        g, th = noisy_detection(np.array([1.5 - 0.01 * k, 0.3, -0.075]), P, rng)
        single.update(g, th)
        imm.update(g, th)
    np.testing.assert_allclose(imm.position, single.position, atol=1e-12)
    np.testing.assert_allclose(imm.covariance, single.covariance, atol=1e-12)
    np.testing.assert_allclose(imm.mode_probability, [0.5, 0.5])


def test_imm_turns_to_its_manoeuvre_modes_when_a_neighbour_jumps():
    """A neighbour standing still for 3 s, then walking off at 0.15 m/s: the IMM believes
    the steady mode before, its other modes after, and has the new velocity sooner than a
    PLKF with the steady mode's Q alone."""

    from cbc_estimation.imm import DEFAULT_MODES, IMMParams
    rng = np.random.default_rng(7)
    imm_tracker = Tracker(P, imm=IMMParams())
    steady = DEFAULT_MODES[0]
    steady_tracker = Tracker(replace(P, sigma_p2=steady.sigma_p2, sigma_v2=steady.sigma_v2))
    p, v_after = np.array([1.5, 0.4, -0.075]), np.array([0.0, 0.15, 0.0])
    imm_err, steady_err = [], []
    for k in range(150):
        if k == 90:
            steady_before = imm_tracker.tracks[0].filter.mode_probability[0]
        if k >= 90:
            p = p + DT * v_after
        d = det(p, rng)
        imm_tracker.step(k * DT, [d])
        steady_tracker.step(k * DT, [d])
        if 95 <= k < 120:             # the first second after the jump
            imm_err.append(np.linalg.norm(imm_tracker.tracks[0].filter.velocity - v_after))
            steady_err.append(np.linalg.norm(steady_tracker.tracks[0].filter.velocity - v_after))
        if k == 100:
            manoeuvring = 1.0 - imm_tracker.tracks[0].filter.mode_probability[0]
    assert len(imm_tracker.tracks) == 1 and steady_before > 0.8 and manoeuvring > 0.5
    assert np.mean(imm_err) < 0.75 * np.mean(steady_err)         # measured: 0.031 against 0.053 m/s
    assert np.linalg.norm(imm_tracker.tracks[0].filter.position - p) < 0.05


def test_imm_params_name_what_is_wrong():
    from cbc_estimation.imm import IMMParams, MotionMode
    from cbc_sim.errors import ConfigError
    with pytest.raises(ConfigError, match="at least 2 motion modes"):
        IMMParams((MotionMode("only", 1e-6, 1e-5),)).validate()
    with pytest.raises(ConfigError, match=r"imm.modes\[1\].sigma_v2"):
        IMMParams((MotionMode("a", 1e-6, 1e-5), MotionMode("b", 1e-6, -1.0))).validate()
    with pytest.raises(ConfigError, match="imm.switch_rate_hz"):
        IMMParams(switch_rate_hz=0.0).validate()
    with pytest.raises(ConfigError, match="imm_sigma_p2.*imm_sigma_v2"):
        IMMParams.from_lists([1e-6], [1e-5, 1e-3], 0.5)
    with pytest.raises(ConfigError, match="imm"):
        Tracker(P, imm=IMMParams(switch_rate_hz=-1.0))
    modes = IMMParams.from_lists([1e-6, 1e-5], [1e-5, 5e-3], 0.5).modes
    assert [(m.sigma_p2, m.sigma_v2) for m in modes] == [(1e-6, 1e-5), (1e-5, 5e-3)]


def test_bench_refuses_a_missing_detector_model(tmp_path, capsys):
    from cbc_estimation import bench
    missing = tmp_path / "no_detector.onnx"
    assert bench.main(["--episodes", "1", "--duration", "1", "--detector", str(missing),
                       "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "--detector" in err
    for weight in ("1.5", "-0.1", "nan"):
        assert bench.main(["--episodes", "1", "--duration", "1", "--detector", str(DETECTOR),
                           "--field-angle-height-weight", weight, "--results", str(tmp_path / "res")]) == 2
        assert "--field-angle-height-weight" in capsys.readouterr().err
    assert not (tmp_path / "res").exists()                # refused before any work


def test_bench_with_free_running_cameras(tmp_path, capsys):
    """--camera-delays-ms: every synthetic detection is where its neighbour was when its camera
    captured, with that age, and every detector box comes from frames drawn at their cameras'
    times; the measurements are scored at the capture (the paper's noise again), and the filter
    without the ages is off across the line of sight while the robots turn."""
    import json

    from cbc_estimation import bench
    delays_ms = [25.0, 16.67, 8.33, 0.0]
    assert bench.main(["--episodes", "1", "--duration", "4", "--mc-runs", "0", "--no-tune", "--no-imm",
                       "--detector", str(DETECTOR), "--camera-delays-ms", ",".join(map(str, delays_ms)),
                       "--results", str(tmp_path)]) == 0
    figures = json.loads((tmp_path / "bench_plkf" / "bench_plkf.json").read_text())["figures"]
    assert figures["camera_delays_s"] == pytest.approx([d * 1e-3 for d in delays_ms])
    from cbc_perception.detector_cli import OnnxDetector
    assert figures["detector_height_weight"] == OnnxDetector(DETECTOR).height_weight > 0   # the model's calibration
    synth = figures["measurements"]
    assert synth["bearing_error_rms_rad"] / np.sqrt(2) == pytest.approx(np.sqrt(P.sigma_mu2), rel=0.1)
    assert abs(synth["azimuth_error_mean_rad"]) < 2e-4
    across = {key: figures[key]["nees_axes"]["tangential"]["average"] for key in ("plkf", "plkf_no_capture_stamps")}
    # measured (seed 0, 4 s): 0.47 with the capture ages, 191 without
    assert across["plkf"] < 2.0 and across["plkf_no_capture_stamps"] > 10 * across["plkf"], across
    # the detector's boxes from frames drawn at their cameras' times, stamped as detector_node
    # stamps them: scored at their capture, their azimuth has no bias from the robots' turns
    # (measured: bias -0.3 mrad, std 3.9 mrad), and the paper-R PLKF's tangential NEES is 7.1
    # with the capture ages, 190 without
    detector = figures["detector"]
    assert abs(detector["measurements"]["azimuth_error_mean_rad"]) < 2e-3
    assert detector["measurements"]["azimuth_error_std_rad"] < 6e-3
    assert detector["plkf_no_capture_stamps"]["nees_axes"]["tangential"]["average"] > \
        5 * detector["plkf"]["nees_axes"]["tangential"]["average"]
    # every scored box is counted in one place against the cameras' seams
    by_seam = detector["measurements"]["by_seam"]
    assert set(by_seam) == set(bench.SEAM_KINDS) and "by_seam" not in synth
    assert sum(f["n"] for f in by_seam.values()) == detector["measurements"]["n"]
    assert by_seam["across a seam"]["n"] > 0 and by_seam["elsewhere"]["n"] > by_seam["across a seam"]["n"]
    text = (tmp_path / "bench_plkf" / "bench_plkf.md").read_text()
    assert "Detector measurements by where the box lies" in text and "| detector | across a seam |" in text
    for bad in ("40", "25,0"):
        assert bench.main(["--episodes", "1", "--duration", "1", "--detector", "none", "--camera-delays-ms", bad,
                           "--results", str(tmp_path / "bad")]) == 2
        assert "--camera-delays-ms" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_seam_kinds_say_where_a_box_lies_against_the_seams():
    from cbc_estimation.bench import SEAM_KINDS, seam_kinds
    across, left, right = np.array([True, False, False, False]), np.array([True, False, True, False]), np.zeros(4, bool)
    right[1] = True
    assert seam_kinds(across, left, right) == [SEAM_KINDS[0], SEAM_KINDS[1], SEAM_KINDS[1], SEAM_KINDS[2]]


def test_box_robots_are_the_robots_filling_the_boxes():
    from cbc_estimation.bench import box_robots
    ids = np.zeros((20, 40), np.uint8)
    ids[5:15, 10:20] = 3                                  # robot 2 (ids are index + 1)
    ids[5:15, 18:22] = 5                                  # robot 4 in front of its edge
    boxes = np.array([[9.5, 4.0, 20.5, 16.0],
                      [30.0, 0.0, 39.0, 19.0],            # a box on no robot
                      [-5.0, -5.0, 12.0, 8.0]])           # clipped to the image
    assert box_robots(ids, boxes) == [2, -1, 2]
    # a far robot peeking out beside a near one: as many of each in its box, but the box is its own
    ids = np.zeros((20, 60), np.uint8)
    ids[2:18, 10:40] = 3                                  # robot 2, near: 30 x 16 px
    ids[8:12, 40:44] = 5                                  # robot 4, far, mostly hidden behind it
    assert box_robots(ids, np.array([[36.0, 8.0, 44.0, 12.0]])) == [4]
    assert box_robots(ids, np.zeros((0, 4))) == []


def test_one_track_per_robot():
    rng = np.random.default_rng(4)
    a = np.array([1.5, 0.2, -0.075])

    def split_boxes(tracker):        # one robot seen as two boxes 3 deg apart, every frame
        for k in range(30):
            g, th = noisy_detection(a, P, rng)
            c, s_ = np.cos(0.05), np.sin(0.05)
            g2 = np.array([c * g[0] - s_ * g[1], s_ * g[0] + c * g[1], g[2]])
            tracker.step(k * DT, [Detection(g, th), Detection(g2, th)])
        return tracker.tracks

    tracker = Tracker(P)
    tracks = split_boxes(tracker)
    assert len(tracks) == 1 and tracks[0].track_id == 0
    assert tracker.next_id == 1 and tracker.association.second_boxes == 30    # every frame's second box
    assert len(split_boxes(Tracker(P, merge_distance_m=0.0))) == 2
    # A coasting track yields to a measured one on the same robot, even a younger one.
    tr = Tracker(P)
    for k in range(10):
        tr.step(k * DT, [det(a, rng)])
    coasting = tr.tracks[0]
    fresh = deepcopy(coasting)
    fresh.track_id, fresh.hits, fresh.detection_index = 99, 1, 0
    coasting.detection_index = -1
    coasting.filter.kf.x[1, 0] += 0.25                    # it drifted while unseen
    tr.tracks = [coasting, fresh]
    tr._merge_duplicates()
    assert [t.track_id for t in tr.tracks] == [99]
    # Two robots 0.5 m apart stay two tracks.
    b = a + np.array([0.0, 0.5, 0.0])
    tr = Tracker(P)
    for k in range(30):
        tr.step(k * DT, [det(a, rng), det(b, rng)])
    assert len(tr.tracks) == 2


def test_a_detection_outside_its_own_tracks_gate_keeps_the_track():
    """A converged track's robot is seen outside the track's gate but within the merge
    distance: the detection updates that track, which keeps its id, and counts as a gate
    miss.  Seen 0.2 m further out along its bearing, the update moves the track towards it.
    Seen 0.2 m to the side, the pseudo-linear update would pull the track towards the
    observer (about 1 m here), so the track restarts at the detection, with its id.  With
    merging off each starts a second track, as every unmatched detection did before."""
    rng = np.random.default_rng(5)
    a = np.array([2.0, 0.3, -0.075])

    def run(seen_at, params, merge_distance_m=None):
        tracker = Tracker(params, merge_distance_m=merge_distance_m)
        for k in range(60):
            tracker.step(k * DT, [det(a, rng, params)])
        g, theta = seen_at / np.linalg.norm(seen_at), float(true_field_angle(seen_at, P.diameter_m))
        predicted = deepcopy(tracker.tracks[0].filter)
        predicted.predict(DT)                                                 # to the next frame, as step() will
        y, S = predicted.innovation(*predicted.measurement_model(g, theta))
        assert y @ np.linalg.solve(S, y) > tracker.gate                      # outside the gate
        unguarded = deepcopy(predicted)
        unguarded.update(g, theta)
        tracker.step(60 * DT, [Detection(g, theta)])
        return tracker, predicted.position, unguarded.position

    # small Q, and a field angle 10x sharper than the paper's, so that a radial miss leaves the gate
    sharp = replace(P, sigma_p2=1e-4, sigma_v2=1e-3, sigma_omega2=1e-6)
    further = a * (1 + 0.2 / np.linalg.norm(a))
    tracker, before, _ = run(further, sharp)
    assert [t.track_id for t in tracker.tracks] == [0] and tracker.next_id == 1 and tracker.tracks[0].hits == 61
    assert tracker.association.gate_misses == 1 and tracker.association.restarts == 0
    assert np.linalg.norm(tracker.tracks[0].filter.position - further) < np.linalg.norm(before - further) - 0.02
    aside = a + np.array([0.0, 0.2, 0.0])
    tracker, before, unguarded = run(aside, replace(P, sigma_p2=1e-4, sigma_v2=1e-3))
    assert np.linalg.norm(unguarded - aside) > 0.8                          # measured: 1.1 m
    assert [t.track_id for t in tracker.tracks] == [0] and tracker.next_id == 1 and tracker.tracks[0].hits == 61
    assert tracker.association.gate_misses == 1 and tracker.association.restarts == 1
    assert np.allclose(tracker.tracks[0].filter.position, aside) and tracker.tracks[0].born_s == 60 * DT
    tracker, _, _ = run(aside, replace(P, sigma_p2=1e-4, sigma_v2=1e-3), merge_distance_m=0.0)
    newest = max(tracker.tracks, key=lambda t: t.track_id)
    assert newest.born_s == 60 * DT and np.allclose(newest.filter.position, aside)
    assert tracker.association.gate_misses == 0


def test_a_yaw_rate_a_frame_late_needs_sigma_yaw2_in_the_imm():
    """The observer's heading is disturbed (0.3 rad/sqrt(s)) and its odometry's yaw rate arrives
    one frame late: the IMM's small Q lets its own robots' detections fall outside its gates
    frame after frame (the tracker folds them in as gate misses, or restarts the tracks)
    unless sigma_yaw2 accounts for the error; the paper's PLKF absorbs it."""
    from cbc_sim.kinematics import rotate
    from cbc_sim.params import SimParams
    from cbc_sim.scenarios import make_swarm

    def tracks_started_and_gate_misses(params, imm):
        sim = SimParams()
        sim.scenario.name = "two_groups"
        swarm = make_swarm(sim.validate(), 1, np.random.default_rng(0))
        rng, tracker, late = np.random.default_rng(1), Tracker(params, imm=imm), np.zeros(3)
        for k in range(150):
            pos, yaw = swarm.pos[0], swarm.yaw[0]
            near = [j for j in range(swarm.n_agents) if j != 1 and np.linalg.norm(pos[j] - pos[1]) < 3.0]
            tracker.set_odometry(late[:2], float(late[2]))
            tracker.step(k * DT, [det(np.r_[rotate(pos[j] - pos[1], -yaw[1]), -0.075], rng) for j in near])
            c, _ = swarm.expert_command()
            late = np.r_[c[0, 1, :2], swarm.yaw_rate[0, 1]] if swarm.yaw_rate is not None else np.zeros(3)
            swarm.step(c)
        return tracker.next_id, tracker.association.gate_misses

    assert tracks_started_and_gate_misses(P, None) == (2, 0)                 # the two neighbours in range
    started, misses = tracks_started_and_gate_misses(P, IMMParams())
    assert misses > 30 and started == 2                  # measured: 237 misses; the tracks and ids are kept
    assert tracks_started_and_gate_misses(replace(P, sigma_yaw2=0.18), IMMParams()) == (2, 0)
    with pytest.raises(Exception, match="sigma_yaw2"):
        replace(P, sigma_yaw2=-1.0).validate()
