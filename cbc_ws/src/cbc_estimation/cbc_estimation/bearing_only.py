"""Baseline: a bearing-only extended Kalman filter (the box size is not used).

Same state and transition as the PLKF; the measurement is the bearing's azimuth and
elevation (rad) with noise variance sigma_mu^2.  Range is only observable through the
relative motion, so a track starts at an assumed range `initial_range_m` with a wide
variance.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .plkf import PLKFParams, check_measurement, predict_relative_state


def _angles(p: np.ndarray) -> np.ndarray:
    return np.array([np.arctan2(p[1], p[0]), np.arctan2(p[2], np.hypot(p[0], p[1]))])


def _jacobian(x: np.ndarray) -> np.ndarray:
    px, py, pz = x[:3, 0]
    rxy2 = px * px + py * py
    rxy = np.sqrt(max(rxy2, 1e-12))
    r2 = rxy2 + pz * pz
    H = np.zeros((2, 6))
    H[0, 0], H[0, 1] = -py / max(rxy2, 1e-12), px / max(rxy2, 1e-12)
    H[1, 0] = -px * pz / (r2 * rxy)
    H[1, 1] = -py * pz / (r2 * rxy)
    H[1, 2] = rxy / r2
    return H


class BearingOnlyKF:
    def __init__(self, bearing: np.ndarray, params: PLKFParams, initial_range_m: float = 1.5,
                 initial_range_std_m: float = 1.0) -> None:
        self.params = params
        g = check_measurement(bearing, 1.0)
        ekf = ExtendedKalmanFilter(dim_x=6, dim_z=2)
        ekf.x = np.r_[initial_range_m * g, np.zeros(3)].reshape(6, 1)
        P = np.zeros((6, 6))
        P[:3, :3] = initial_range_std_m ** 2 * np.outer(g, g) + (initial_range_m ** 2 * 1e-2) * np.eye(3)
        P[3:, 3:] = params.sigma_v0 ** 2 * np.eye(3)
        ekf.P = P
        ekf.R = params.sigma_mu2 * np.eye(2)
        self.ekf = ekf

    @property
    def position(self) -> np.ndarray:
        return self.ekf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.ekf.x[3:, 0].copy()

    def predict(self, dt_s: float, yaw_change_rad: float = 0.0, own_velocity_before: np.ndarray | None = None,
                own_velocity: np.ndarray | None = None) -> None:
        """As PLKF.predict: the same transition and ego-motion."""
        predict_relative_state(self.ekf, dt_s, self.params, yaw_change_rad, own_velocity_before, own_velocity)

    def update(self, bearing: np.ndarray) -> None:
        g = check_measurement(bearing, 1.0)
        z = _angles(g)

        def residual(a, b):
            d = a - b
            d[0] = (d[0] + np.pi) % (2 * np.pi) - np.pi
            return d

        self.ekf.update(z.reshape(2, 1), HJacobian=_jacobian, Hx=lambda x: _angles(x[:3, 0]).reshape(2, 1),
                        residual=lambda a, b: residual(a.ravel(), b.ravel()).reshape(2, 1))
