"""Pseudo-linear Kalman filter (PLKF) for one neighbour seen by a camera.

State x = [p, v] in R^6: the neighbour's position relative to the observer and its
velocity relative to the observer (m, m/s), both in the observer's body frame
(x forward, y left, z up; z is kept so the same code serves flying robots).

Transition  x_{t+dt} = F x_t, F = [[I, dt I], [0, I]], dt from message stamps;
            Q = diag(sigma_p^2 I, sigma_v^2 I) * dt (the paper's sigma^2 read as noise
            densities per second, so the filter behaves the same at any frame rate).
Measurement a detection gives the unit bearing g and the field angle theta (rad): the
            horizontal (azimuthal) angle the neighbour's known diameter l spans in the
            cylindrical panorama.  For a vertical cylinder, and for a sphere at any
            elevation, that angle fixes the horizontal distance
            rho = (l / 2) / sin(theta / 2).  Pseudo-measurement z = (rho / |g_xy|) g (the
            point along g at horizontal distance rho), H = [I 0], and
            R = (rho / |g_xy|)^2 sigma_mu^2 I + (drho/dtheta)^2 sigma_omega^2 u u^T,
            u = g / |g_xy|, drho/dtheta = -rho / (2 tan(theta / 2)),
            with rho and theta those of the current estimate (|p_xy| and the angle it would
            subtend); for the first measurement of a track (no estimate yet) the measured ones.
            For small theta and level bearings this is the paper's z = (l / theta) g and
            R = |p|^2 (sigma_mu^2 I + sigma_omega^2 / theta^2 g g^T).  Why not the paper's
            form as written: l / theta reads short by 1.5% at 0.5 m (about one noise std
            there), and a theta taken from the measurement in R weights frames that happen
            to read near more heavily, which pulled a static neighbour at 3 m in by 7 cm.
Initial state p = z, v = 0, P = blockdiag(R(z), sigma_v0^2 I): the velocity is unknown
            up to the robots' speeds.
Ego-motion  the observer's own motion from odometry is taken out between frames:
            positions and velocities are rotated by the observer's yaw change, the
            change of its own velocity is subtracted from the relative velocity, and its
            own velocity is kept from turning with the frame (predict_relative_state).
Capture age a detection captured age seconds before the filter's time (free-running cameras:
            tracks.py step 1) has its bearing turned to the filter's body frame by the
            observer's rotation since (bearing_at_frame), and the neighbour was then where the
            relative motion puts it age earlier: z = p - age v + noise, H = [I, -age I]
            (observation_matrix).  Without the velocity term a neighbour crossing at a relative
            0.4 m/s reads 10 mm behind from a 25-ms-old frame (test_plkf).
Odometry   its yaw change may be wrong (noise, or a yaw rate a frame late): sigma_yaw^2
            (rad^2/s) adds the turn of the whole state by that error to Q.  0 by default, as
            the paper's Q is large enough to absorb it; the IMM's small Q is not.
Measurement bias (optional, off by default: the paper's filter has none)
            a real detector's errors are not white: each (observer, neighbour) pair's
            bearing and field angle carry a slowly varying bias (cbc bench plkf: W times the
            mean square of W-frame error means grows with W up to 4 s).  A filter that
            averages many frames takes that bias for independent noise and grows
            overconfident.  With any of bias_sigma_mu2, _el2, _omega2 > 0 the state gains the
            biases of the three angles, beta = [azimuth, elevation, field angle] (rad), each a
            first-order Gauss-Markov process (Bryson and Henrikson's state augmentation for
            coloured measurement noise): x = [p, v, beta], z = p + J beta + white noise
            (H = [I 0 J]), J = dz/d(angles) at the estimate (bias_jacobian), beta_{t+dt} =
            a beta_t + w, a = exp(-dt / bias_time_s), Cov(w) = (1 - a^2) Sigma, Sigma =
            diag(bias_sigma_mu2, bias_sigma_el2, bias_sigma_omega2) (bias_variances).  R then
            holds the rest only (cbc bench plkf fits it with the rest's frame-to-frame
            correlation counted: noise_fit.bias_model_r).  The biases are angles of the camera,
            so they do not turn with the body frame, and a field-angle bias moves z along
            the line of sight wherever that lies now.  Why not a body-frame vector b with
            Cov(b) = R's form at the bias levels, the model until 2026-12-18: b kept the
            field angle's large radial variance where the line of sight had been, and as a
            neighbour's bearing turned that variance lay across the new one.  On the
            detector's boxes the considered-bias IMM's NEES across the line of sight (1 dof)
            read 0.42 (seeds 0-3) and 0.59 (10-13); with the angle biases 1.03 and 1.10 (the
            bench's recorded episodes replayed, AMD EPYC).  A track starts with p = z,
            beta = 0, Cov(p) = R + J Sigma J^T, Cov(beta) = Sigma, Cov(p, beta) = -J Sigma
            (z = p + J beta + n).  position / velocity / covariance give the [p, v] part, so
            nothing downstream changes.
            Measured (cbc bench plkf, held-out seeds 10-13, the IMM): the planar NEES holds its
            dof (4.37, track interval 3.90-4.84; the frame-correlated R: 5.42), the position
            NEES comes down from 4.79 to 3.89 but stays above 3, and the position error grows
            (0.017 +- 0.034 m against 0.015 +- 0.023 m).  Why: with the IMM's steady mode b is
            the quicker state (its Q is (1 - a^2) B per frame, p's nearly 0), so a change of the
            neighbour's relative motion goes into b for a while, and a track that took another
            robot's detections kept a 0.5 m "bias".  The smaller R (white part only) also
            gates more detections out: 490 tracks started against 207.  (Those figures are
            from before the gate-miss rule of tracks.py, the correlated R and the angle
            biases of 2026-12-18.)
Considered bias (bias_consider, Schmidt-Kalman; kalman_update)
            the same model, but the gain's bias rows are 0: beta's estimate stays 0 and only its
            covariance and cross-covariance with [p, v] are carried, so the bias cannot take
            the neighbour's motion.  Measured (the IMM, the same fitted levels, cbc bench plkf
            at its defaults and with --seed 10, the tracker's gate-miss rule of tracks.py step 6,
            R counting the rest's lag-1 correlation, the angle biases; AMD EPYC): position
            error 0.0151 +- 0.0247 m on seeds 10-13 (estimated bias 0.0154 +- 0.0251), NEES
            position 3.40 (track interval 3.13-3.67, overconfident: its radial and vertical
            parts) and planar 3.85 (3.51-4.20, holds); on seeds 0-3 position 2.91 (2.59-3.23,
            holds) and planar 3.27 (2.97-3.57, cautious: its velocity part).
Defaults are the paper's: sigma_p^2 = 0.05, sigma_v^2 = 0.1, sigma_mu^2 = 1e-6,
sigma_omega^2 = 1e-4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from cbc_sim.camera import subtended_distance_m
from cbc_sim.errors import require_range


STATE_DIM_WITH_BIAS = 9          # x = [p, v, b]; without the bias states x = [p, v]


@dataclass
class PLKFParams:
    sigma_p2: float = 0.05        # position process noise density, m^2/s
    sigma_v2: float = 0.1         # velocity process noise density, m^2/s^3
    sigma_mu2: float = 1e-6       # bearing noise variance, rad^2
    sigma_omega2: float = 1e-4    # field-angle noise variance, rad^2
    diameter_m: float = 0.3       # l: physical diameter of a neighbour
    sigma_v0: float = 0.4         # initial velocity std, m/s (robots move at <= 0.2 m/s each)
    sigma_yaw2: float = 0.0       # odometry yaw-rate error density, rad^2/s (0: the odometry is exact, the paper's)
    sigma_el2: float = 0.0        # vertical (elevation) bearing noise variance, rad^2 (0: sigma_mu2, the paper's R)
    bias_sigma_mu2: float = 0.0   # variance of the bearing errors' slowly varying part, rad^2 (all three
                                  # bias_sigma_* 0: no bias states, the paper's filter)
    bias_sigma_el2: float = 0.0   # the same for the elevation, rad^2 (0: bias_sigma_mu2)
    bias_sigma_omega2: float = 0.0  # the same for the field angle, rad^2
    bias_time_s: float = 2.0      # correlation time of that part (Gauss-Markov), s
    bias_consider: bool = False   # True: b is a consider state (Schmidt-Kalman): its covariance is
                                  # carried, its estimate stays 0 (see the module docstring)

    @property
    def has_bias(self) -> bool:
        """Whether the state carries the measurement bias b (x = [p, v, b], 9-D)."""
        return self.bias_sigma_mu2 > 0 or self.bias_sigma_el2 > 0 or self.bias_sigma_omega2 > 0

    @property
    def state_dim(self) -> int:
        return STATE_DIM_WITH_BIAS if self.has_bias else 6

    def validate(self) -> "PLKFParams":
        for name in ("sigma_p2", "sigma_v2", "sigma_mu2", "sigma_omega2", "diameter_m", "sigma_v0"):
            require_range(name, getattr(self, name), 0.0, lo_open=True)
        require_range("sigma_yaw2", self.sigma_yaw2, 0.0)
        for name in ("sigma_el2", "bias_sigma_mu2", "bias_sigma_el2", "bias_sigma_omega2"):
            require_range(name, getattr(self, name), 0.0)
        require_range("bias_time_s", self.bias_time_s, 0.0, lo_open=True)
        return self


class MeasurementError(ValueError):
    """A detection that cannot be used (the reason is the message)."""


MIN_LEVEL = 0.1     # |g_xy| of the steepest usable bearing (84 deg elevation)
IDENTITY_3 = np.eye(3)
IDENTITY_3.setflags(write=False)


def vector_length(v: np.ndarray) -> float:
    """|v| of a 1-D float array, the value np.linalg.norm gives (sqrt(v . v)) without its
    argument handling: the filters take millions of these per bench run, on 2- and 3-vectors."""
    return math.sqrt(v @ v)


def check_measurement(bearing: np.ndarray, theta: float) -> np.ndarray:
    """Unit bearing as float array, or MeasurementError for NaN/inf, theta outside (0, pi),
    a zero bearing or one so steep that the field angle no longer gives a distance."""
    g = np.asarray(bearing, float).reshape(3)
    if not np.isfinite(g).all() or not np.isfinite(theta):
        raise MeasurementError("NaN or inf in bearing or field angle")
    if theta <= 0:
        raise MeasurementError(f"field angle {theta:.4g} rad is not positive")
    if theta >= np.pi:
        raise MeasurementError(f"field angle {theta:.4g} rad is not below pi (nothing spans that)")
    norm = vector_length(g)
    if norm < 1e-9:
        raise MeasurementError("zero bearing vector")
    if vector_length(g[:2]) < MIN_LEVEL * norm:
        raise MeasurementError(f"bearing {np.round(g / norm, 3).tolist()} is within 6 deg of vertical")
    return g / norm


def horizontal_range(theta: float, diameter_m: float) -> float:
    """rho = (l / 2) / sin(theta / 2) (m): the horizontal distance at which a robot of
    diameter l spans the azimuthal field angle theta."""
    return subtended_distance_m(theta, diameter_m)


def pseudo_measurement(bearing: np.ndarray, theta: float, diameter_m: float) -> np.ndarray:
    """z = (rho / |g_xy|) g (m): the point along the bearing at horizontal distance rho."""
    g = np.asarray(bearing, float).reshape(3)
    return horizontal_range(theta, diameter_m) / vector_length(g[:2]) * g


def field_angle_sensitivity(range_m: float, diameter_m: float) -> tuple[float, float]:
    """(rho, drho/dtheta): the horizontal distance range_m held at >= l (robots in contact),
    and how it changes with the field angle theta = 2 asin(l / (2 rho)) there (m/rad, < 0)."""
    rho = max(float(range_m), diameter_m)
    theta = 2.0 * np.arcsin(0.5 * diameter_m / rho)
    return rho, -rho / (2.0 * np.tan(0.5 * theta))


def angular_covariance(range_m: float, bearing: np.ndarray, diameter_m: float, mu2: float, el2: float,
                       omega2: float) -> np.ndarray:
    """Covariance (m^2) of the pseudo-measurement's error along `bearing` for a neighbour at
    horizontal distance range_m when the bearing errs by mu2 per axis (the vertical by el2
    instead when el2 > 0) and the field angle by omega2 (rad^2):
    (rho / |g_xy|)^2 mu2 I + (drho/dtheta)^2 omega2 u u^T, u = g / |g_xy|,
    theta = 2 asin(l / (2 rho)); rho is held at >= l (field_angle_sensitivity) so that it
    stays positive definite when an estimate drifts inside that."""
    g = np.asarray(bearing, float).reshape(3, 1)
    level = vector_length(g[:2, 0])
    rho, drho_dtheta = field_angle_sensitivity(range_m, diameter_m)
    u = g / level
    angular = (rho / level) ** 2 * mu2 * IDENTITY_3
    if el2 > 0:
        # An elevation error moves z vertically.  A ground robot's relative z never changes, so a
        # filter with a long memory averages it over seconds, and the detector's elevation errors
        # persist that long (cbc bench plkf: their 2-s means): the vertical gets its own level.
        angular[2, 2] = (rho / level) ** 2 * el2
    return angular + drho_dtheta ** 2 * omega2 * (u @ u.T)


def measurement_covariance(range_m: float, bearing: np.ndarray, p: PLKFParams) -> np.ndarray:
    """R (m^2) of a pseudo-measurement along `bearing` for a neighbour at horizontal
    distance range_m (the estimate's, so that R does not depend on the frame's own noise):
    angular_covariance with the white noise levels sigma_mu2 (sigma_el2), sigma_omega2."""
    return angular_covariance(range_m, bearing, p.diameter_m, p.sigma_mu2, p.sigma_el2, p.sigma_omega2)


def bias_variances(p: PLKFParams) -> np.ndarray:
    """Stationary variances (rad^2) of the angle biases beta = [azimuth, elevation, field
    angle] (the elevation's bias_sigma_el2, or bias_sigma_mu2 where that is 0)."""
    return np.array([p.bias_sigma_mu2, p.bias_sigma_el2 if p.bias_sigma_el2 > 0 else p.bias_sigma_mu2,
                     p.bias_sigma_omega2])


def bias_jacobian(position: np.ndarray, diameter_m: float) -> np.ndarray:
    """J (m/rad, 3 x 3): how far the pseudo-measurement z = rho (cos az, sin az, tan el) moves
    per radian of azimuth, elevation and field-angle error (its columns) for a neighbour at
    `position` (m, body frame; the estimate): rho t, (rho / |g_xy|^2) e_z and
    (drho/dtheta) g / |g_xy|, with t the horizontal unit vector across the line of sight.
    rho is held at >= l (field_angle_sensitivity)."""
    position = np.asarray(position, float).reshape(3)
    norm = vector_length(position)
    g = position / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    if vector_length(g[:2]) < MIN_LEVEL:
        g = np.array([MIN_LEVEL, 0.0, np.sqrt(1 - MIN_LEVEL ** 2)])
    level = vector_length(g[:2])
    rho, drho_dtheta = field_angle_sensitivity(vector_length(position[:2]), diameter_m)
    across = np.array([-g[1], g[0], 0.0]) / level
    J = np.zeros((3, 3))
    J[:, 0] = rho * across
    J[2, 1] = rho / level ** 2
    J[:, 2] = drho_dtheta * g / level
    return J


def observation_matrix(state_dim: int, bias_jacobian_m: np.ndarray | None = None,
                       capture_age_s: float = 0.0) -> np.ndarray:
    """H (3 x state_dim) of a pseudo-measurement captured capture_age_s before the state's time:
    z = p - age v (+ J beta, J = bias_jacobian_m, which a 9-D state needs).  The neighbour was
    where the relative motion puts it that long ago (its bearing already turned to the state's
    body frame: bearing_at_frame)."""
    H = np.zeros((3, state_dim))
    H[:, :3] = IDENTITY_3
    H[:, 3:6] = -capture_age_s * IDENTITY_3
    if state_dim == STATE_DIM_WITH_BIAS:
        if bias_jacobian_m is None:
            raise ValueError("a state with the angle biases needs their Jacobian (bias_jacobian)")
        H[:, 6:] = bias_jacobian_m
    return H


def measurement_matrix(params: PLKFParams, position: np.ndarray, capture_age_s: float = 0.0) -> np.ndarray:
    """H at the estimate `position` (m): z = p, or z = p + J(position) beta when the state
    carries the angle biases; with capture_age_s, minus age v (observation_matrix)."""
    J = bias_jacobian(position, params.diameter_m) if params.has_bias else None
    return observation_matrix(params.state_dim, J, capture_age_s)


def measurement_model(position: np.ndarray, bearing: np.ndarray, theta: float,
                      params: PLKFParams) -> tuple[np.ndarray, np.ndarray]:
    """(z, R) of a detection for a filter whose position estimate is `position` (m): R is
    taken at the estimate's horizontal distance, not the frame's own."""
    g = check_measurement(bearing, theta)
    return pseudo_measurement(g, theta, params.diameter_m), \
        measurement_covariance(vector_length(np.asarray(position, float)[:2]), g, params)


def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray,
               bias_jacobian_m: np.ndarray | None = None, capture_age_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(y, S): innovation and its covariance of a pseudo-measurement z for the state x [6]
    ([p, v]; H = [I 0]) or [9] ([p, v, beta]; H = [I 0 J], J = bias_jacobian_m, which a
    9-D state needs) with covariance P; captured capture_age_s before the state's time, H's
    velocity block is -age I (observation_matrix)."""
    if capture_age_s:
        H = observation_matrix(len(x), bias_jacobian_m, capture_age_s)
        return z - H @ x, H @ P @ H.T + R
    if len(x) == STATE_DIM_WITH_BIAS:    # H = [I 0 J], written out: this runs for every track and detection pair
        if bias_jacobian_m is None:
            raise ValueError("a state with the angle biases needs their Jacobian (bias_jacobian)")
        J = bias_jacobian_m
        cross = P[:3, 6:] @ J.T
        return z - x[:3] - J @ x[6:], P[:3, :3] + cross + cross.T + J @ P[6:, 6:] @ J.T + R
    return z - x[:3], P[:3, :3] + R


def kalman_update(kf, z: np.ndarray, R: np.ndarray, consider_bias: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One Kalman update of the filterpy filter `kf` (x [6 or 9, 1], P, and H at the prior
    estimate: measurement_matrix) with the pseudo-measurement z (m) of covariance R;
    returns the prior's (y, S).

    consider_bias (9-D state only): the Schmidt-Kalman update.  The gain's bias rows are 0,
    so beta's estimate stays 0 while its covariance and its cross-covariance with [p, v] are
    carried; with that suboptimal gain P follows the Joseph form, which holds for any gain.
    Why: estimated, b is the quicker state in a filter whose motion model is stiff (the
    IMM's steady mode), and a change of the neighbour's relative motion goes into b."""
    if not (consider_bias and kf.x.shape[0] == STATE_DIM_WITH_BIAS):
        kf.update(z.reshape(3, 1), R=R)
        return kf.y[:, 0], kf.S      # filterpy keeps the prior's innovation (new arrays each update)
    x, P, H = kf.x[:, 0], kf.P, kf.H
    y, S = z - H @ x, H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T                 # P H^T S^-1 (P, S symmetric)
    K[6:] = 0.0
    I_KH = np.eye(STATE_DIM_WITH_BIAS) - K @ H
    kf.x = (x + K @ y).reshape(-1, 1)
    kf.P = I_KH @ P @ I_KH.T + K @ R @ K.T
    kf.y, kf.S, kf.K = y.reshape(3, 1), S, K
    return y, S


def state_bias_jacobian(x: np.ndarray, params: PLKFParams) -> np.ndarray | None:
    """J (bias_jacobian) at the state x's position, or None for a 6-D state (no angle biases,
    nothing to compute: the paper's filter runs this for every track and detection pair)."""
    return bias_jacobian(x[:3], params.diameter_m) if len(x) == STATE_DIM_WITH_BIAS else None


def measurement_bias_m(x: np.ndarray, params: PLKFParams) -> np.ndarray:
    """J beta (m): the effect of the state x's angle biases on the pseudo-measurement at x's
    position (zeros for a 6-D state)."""
    J = state_bias_jacobian(x, params)
    return np.zeros(3) if J is None else J @ x[6:]


def yaw_rotation(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def bearing_at_frame(bearing: np.ndarray, capture_age_s: float, yaw_rate_radps: float) -> np.ndarray:
    """A unit bearing measured capture_age_s before its frame's stamp, in the body frame at that
    stamp: the body turned by yaw_rate x age since, and coordinates turn back."""
    return bearing if not capture_age_s else yaw_rotation(-yaw_rate_radps * capture_age_s) @ bearing


def predict_relative_state(kf, dt_s: float, params: PLKFParams, yaw_change_rad: float = 0.0,
                           own_velocity_before: np.ndarray | None = None,
                           own_velocity: np.ndarray | None = None) -> None:
    """Propagate the relative state [p, v] (and the angle biases beta, if the state has them) of a
    filterpy filter `kf` (x [6 or 9, 1], P) by dt_s seconds of constant velocity, with the
    observer's own motion taken out.

    The observer drives at own_velocity u (m/s, its body frame; None: standing) over the
    interval, after u_before until then (None: the same), and turns by yaw_change_rad.  With
    v = R(-psi) v_j - u the relative velocity in the body frame, the interval moves p by
    dt (v + u_before - u) and ends with v' = R(-dpsi) (v + u_before) - u in the new body
    frame: the neighbour's own velocity turns with the frame, the observer's does not (a
    neighbour standing still stays at v = -u while the observer drives a circle).
    """
    if dt_s < 0:
        raise MeasurementError(f"negative time step {dt_s} s")
    n = kf.x.shape[0]
    u = np.zeros(3) if own_velocity is None else np.asarray(own_velocity, float)
    u_before = u if own_velocity_before is None else np.asarray(own_velocity_before, float)
    kf.x[3:6, 0] += u_before - u
    F = np.eye(n)
    F[:3, 3:6] = dt_s * IDENTITY_3
    Q = np.zeros((n, n))
    Q[:6, :6] = np.diag([params.sigma_p2] * 3 + [params.sigma_v2] * 3) * dt_s
    if n == STATE_DIM_WITH_BIAS:
        # the bias decays towards 0 with its correlation time and is renewed at its stationary level
        decay = np.exp(-dt_s / params.bias_time_s)
        F[6:, 6:] = decay * IDENTITY_3
        Q[6:, 6:] = np.diag((1.0 - decay ** 2) * bias_variances(params))
    kf.F = F
    if params.sigma_yaw2 > 0:
        # An error in the odometry's yaw change turns the whole relative state with the frame:
        # d(R(-dpsi) x)/d(dpsi) at dpsi = 0 is (y, -x) for p and v (the angle biases do not turn).
        x = kf.x[:, 0]
        turn = np.zeros(n)
        for k in (0, 3):
            turn[k:k + 2] = x[k + 1], -x[k]
        Q = Q + params.sigma_yaw2 * dt_s * np.outer(turn, turn)
    kf.Q = Q
    kf.predict()
    if yaw_change_rad:
        # New body frame = old frame rotated by the yaw change: coordinates rotate back.
        # The angle biases stay: an azimuth error is an angle in the camera, whatever the heading.
        rotation = yaw_rotation(-yaw_change_rad)
        T = np.eye(n)
        T[:3, :3] = T[3:6, 3:6] = rotation
        kf.x = T @ kf.x
        kf.P = T @ kf.P @ T.T
        kf.x[3:6, 0] += rotation @ u - u


class PLKF:
    """One neighbour's filter (filterpy KalmanFilter underneath)."""

    def __init__(self, bearing: np.ndarray, theta: float, params: PLKFParams) -> None:
        self.params = params
        g = check_measurement(bearing, theta)
        z = pseudo_measurement(g, theta, params.diameter_m)
        n = params.state_dim
        kf = KalmanFilter(dim_x=n, dim_z=3)
        kf.x = np.zeros((n, 1))
        kf.x[:3, 0] = z
        kf.P = np.zeros((n, n))
        kf.P[:3, :3] = measurement_covariance(vector_length(z[:2]), g, params)
        kf.P[3:6, 3:6] = params.sigma_v0 ** 2 * IDENTITY_3
        if n == STATE_DIM_WITH_BIAS:
            # z = p + J beta + n, beta ~ N(0, Sigma): p = z - J beta - n
            J, Sigma = bias_jacobian(z, params.diameter_m), np.diag(bias_variances(params))
            kf.P[:3, :3] += J @ Sigma @ J.T
            kf.P[6:, 6:] = Sigma
            kf.P[:3, 6:] = -J @ Sigma
            kf.P[6:, :3] = kf.P[:3, 6:].T
        kf.H = measurement_matrix(params, z)
        self.kf = kf

    @property
    def position(self) -> np.ndarray:
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:6, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Cov([p, v]) (6 x 6; the bias states, if any, left out)."""
        return self.kf.P[:6, :6].copy()

    def predict(self, dt_s: float, yaw_change_rad: float = 0.0, own_velocity_before: np.ndarray | None = None,
                own_velocity: np.ndarray | None = None) -> None:
        """Propagate dt_s seconds while the observer turns by yaw_change_rad and drives at
        own_velocity (m/s, body frame; it drove at own_velocity_before until this interval)."""
        predict_relative_state(self.kf, dt_s, self.params, yaw_change_rad, own_velocity_before, own_velocity)

    def measurement_model(self, bearing: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """(z, R) of a detection, R at the current estimate's horizontal distance."""
        return measurement_model(self.position, bearing, theta, self.params)

    @property
    def measurement_bias_m(self) -> np.ndarray:
        """The estimated angle biases' effect on the pseudo-measurement, J beta (m; 0 without
        bias states and for a considered bias)."""
        return measurement_bias_m(self.kf.x[:, 0], self.params)

    def innovation(self, z: np.ndarray, R: np.ndarray, capture_age_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(y, S): innovation and its covariance for a pseudo-measurement captured
        capture_age_s before the filter's time."""
        x = self.kf.x[:, 0]
        return innovation(x, self.kf.P, z, R, state_bias_jacobian(x, self.params), capture_age_s)

    def correct(self, z: np.ndarray, R: np.ndarray, capture_age_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Update with a pseudo-measurement z (m) of covariance R, captured capture_age_s before
        the filter's time; returns the prior's innovation and its covariance (y, S)."""
        self.kf.H = measurement_matrix(self.params, self.position, capture_age_s)   # J at the prior estimate
        return kalman_update(self.kf, z, R, consider_bias=self.params.bias_consider)

    def update(self, bearing: np.ndarray, theta: float, capture_age_s: float = 0.0) -> None:
        """Update with a detection (its bearing in the body frame at the filter's time:
        bearing_at_frame) captured capture_age_s before the filter's time."""
        self.correct(*self.measurement_model(bearing, theta), capture_age_s)
