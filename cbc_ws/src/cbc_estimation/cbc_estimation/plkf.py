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
Odometry   its yaw change may be wrong (noise, or a yaw rate a frame late): sigma_yaw^2
            (rad^2/s) adds the turn of the whole state by that error to Q.  0 by default, as
            the paper's Q is large enough to absorb it; the IMM's small Q is not.
Defaults are the paper's: sigma_p^2 = 0.05, sigma_v^2 = 0.1, sigma_mu^2 = 1e-6,
sigma_omega^2 = 1e-4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from cbc_sim.errors import require_range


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

    def validate(self) -> "PLKFParams":
        for name in ("sigma_p2", "sigma_v2", "sigma_mu2", "sigma_omega2", "diameter_m", "sigma_v0"):
            require_range(name, getattr(self, name), 0.0, lo_open=True)
        require_range("sigma_yaw2", self.sigma_yaw2, 0.0)
        require_range("sigma_el2", self.sigma_el2, 0.0)
        return self


class MeasurementError(ValueError):
    """A detection that cannot be used (the reason is the message)."""


MIN_LEVEL = 0.1     # |g_xy| of the steepest usable bearing (84 deg elevation)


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
    norm = np.linalg.norm(g)
    if norm < 1e-9:
        raise MeasurementError("zero bearing vector")
    if np.linalg.norm(g[:2]) < MIN_LEVEL * norm:
        raise MeasurementError(f"bearing {np.round(g / norm, 3).tolist()} is within 6 deg of vertical")
    return g / norm


def horizontal_range(theta: float, diameter_m: float) -> float:
    """rho = (l / 2) / sin(theta / 2) (m): the horizontal distance at which a robot of
    diameter l spans the azimuthal field angle theta."""
    return 0.5 * diameter_m / np.sin(0.5 * theta)


def pseudo_measurement(bearing: np.ndarray, theta: float, diameter_m: float) -> np.ndarray:
    """z = (rho / |g_xy|) g (m): the point along the bearing at horizontal distance rho."""
    g = np.asarray(bearing, float).reshape(3)
    return horizontal_range(theta, diameter_m) / np.linalg.norm(g[:2]) * g


def measurement_covariance(range_m: float, bearing: np.ndarray, p: PLKFParams) -> np.ndarray:
    """R (m^2) of a pseudo-measurement along `bearing` for a neighbour at horizontal
    distance range_m (the estimate's, so that R does not depend on the frame's own noise).

    R = (rho / |g_xy|)^2 sigma_mu^2 I + (drho/dtheta)^2 sigma_omega^2 u u^T, u = g / |g_xy|,
    theta = 2 asin(l / (2 rho)); rho is held at >= l (robots in contact) so that R stays
    positive definite when an estimate drifts inside that.
    """
    g = np.asarray(bearing, float).reshape(3, 1)
    level = np.linalg.norm(g[:2])
    rho = max(float(range_m), p.diameter_m)
    theta = 2.0 * np.arcsin(0.5 * p.diameter_m / rho)
    drho_dtheta = rho / (2.0 * np.tan(0.5 * theta))
    u = g / level
    angular = (rho / level) ** 2 * p.sigma_mu2 * np.eye(3)
    if p.sigma_el2 > 0:
        # An elevation error moves z vertically.  A ground robot's relative z never changes, so a
        # filter with a long memory averages it over seconds, and the detector's elevation errors
        # persist that long (cbc bench plkf: their 2-s means): the vertical gets its own level.
        angular[2, 2] = (rho / level) ** 2 * p.sigma_el2
    return angular + drho_dtheta ** 2 * p.sigma_omega2 * (u @ u.T)


def measurement_model(position: np.ndarray, bearing: np.ndarray, theta: float,
                      params: PLKFParams) -> tuple[np.ndarray, np.ndarray]:
    """(z, R) of a detection for a filter whose position estimate is `position` (m): R is
    taken at the estimate's horizontal distance, not the frame's own."""
    g = check_measurement(bearing, theta)
    return pseudo_measurement(g, theta, params.diameter_m), \
        measurement_covariance(np.linalg.norm(np.asarray(position)[:2]), g, params)


def innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y, S): innovation and its covariance of a pseudo-measurement z (H = [I 0]) for the
    state x [6] with covariance P."""
    return z - x[:3], P[:3, :3] + R


def yaw_rotation(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def predict_relative_state(kf, dt_s: float, params: PLKFParams, yaw_change_rad: float = 0.0,
                           own_velocity_before: np.ndarray | None = None,
                           own_velocity: np.ndarray | None = None) -> None:
    """Propagate the relative state [p, v] of a filterpy filter `kf` (x [6, 1], P) by dt_s
    seconds of constant velocity, with the observer's own motion taken out.

    The observer drives at own_velocity u (m/s, its body frame; None: standing) over the
    interval, after u_before until then (None: the same), and turns by yaw_change_rad.  With
    v = R(-psi) v_j - u the relative velocity in the body frame, the interval moves p by
    dt (v + u_before - u) and ends with v' = R(-dpsi) (v + u_before) - u in the new body
    frame: the neighbour's own velocity turns with the frame, the observer's does not (a
    neighbour standing still stays at v = -u while the observer drives a circle).
    """
    if dt_s < 0:
        raise MeasurementError(f"negative time step {dt_s} s")
    u = np.zeros(3) if own_velocity is None else np.asarray(own_velocity, float)
    u_before = u if own_velocity_before is None else np.asarray(own_velocity_before, float)
    kf.x[3:, 0] += u_before - u
    F = np.eye(6)
    F[:3, 3:] = dt_s * np.eye(3)
    kf.F = F
    kf.Q = np.diag([params.sigma_p2] * 3 + [params.sigma_v2] * 3) * dt_s
    if params.sigma_yaw2 > 0:
        # An error in the odometry's yaw change turns the whole relative state with the frame:
        # d(R(-dpsi) x)/d(dpsi) at dpsi = 0 is (y, -x) for both p and v.
        x = kf.x[:, 0]
        turn = np.array([x[1], -x[0], 0.0, x[4], -x[3], 0.0])
        kf.Q = kf.Q + params.sigma_yaw2 * dt_s * np.outer(turn, turn)
    kf.predict()
    if yaw_change_rad:
        # New body frame = old frame rotated by the yaw change: coordinates rotate back.
        rotation = yaw_rotation(-yaw_change_rad)
        T = np.zeros((6, 6))
        T[:3, :3] = T[3:, 3:] = rotation
        kf.x = T @ kf.x
        kf.P = T @ kf.P @ T.T
        kf.x[3:, 0] += rotation @ u - u


class PLKF:
    """One neighbour's filter (filterpy KalmanFilter underneath)."""

    def __init__(self, bearing: np.ndarray, theta: float, params: PLKFParams) -> None:
        self.params = params
        g = check_measurement(bearing, theta)
        z = pseudo_measurement(g, theta, params.diameter_m)
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.r_[z, np.zeros(3)].reshape(6, 1)
        kf.P = np.zeros((6, 6))
        kf.P[:3, :3] = measurement_covariance(np.linalg.norm(z[:2]), g, params)
        kf.P[3:, 3:] = params.sigma_v0 ** 2 * np.eye(3)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf = kf

    @property
    def position(self) -> np.ndarray:
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.kf.P.copy()

    def predict(self, dt_s: float, yaw_change_rad: float = 0.0, own_velocity_before: np.ndarray | None = None,
                own_velocity: np.ndarray | None = None) -> None:
        """Propagate dt_s seconds while the observer turns by yaw_change_rad and drives at
        own_velocity (m/s, body frame; it drove at own_velocity_before until this interval)."""
        predict_relative_state(self.kf, dt_s, self.params, yaw_change_rad, own_velocity_before, own_velocity)

    def measurement_model(self, bearing: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """(z, R) of a detection, R at the current estimate's horizontal distance."""
        return measurement_model(self.position, bearing, theta, self.params)

    def innovation(self, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y, S): innovation and its covariance for a pseudo-measurement."""
        return innovation(self.kf.x[:, 0], self.kf.P, z, R)

    def update(self, bearing: np.ndarray, theta: float) -> None:
        z, R = self.measurement_model(bearing, theta)
        self.kf.update(z.reshape(3, 1), R=R)
