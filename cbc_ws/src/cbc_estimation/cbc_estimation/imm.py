"""Interacting multiple model (IMM) PLKF: one neighbour, several motion modes.

Why: one process noise Q cannot fit every neighbour.  In the `two_groups` world the
robots of group I flock at nearly constant velocity (their velocity changes by about
1e-5 m^2/s^3 as a noise density), the walkers of group II turn at random (about 5e-3
m^2/s^3 per axis) and turn back home in a single step at the edge of their area (a
0.1-0.2 m/s jump).  A Q tuned so that the NEES averages its degrees of freedom over all
of them is far too cautious for the first and overconfident for the second
(`cbc bench plkf`, Monte Carlo table by pair group).  The IMM runs one PLKF per mode,
the modes differing only in Q, and weighs them by how well each predicts the
measurements (Blom and Bar-Shalom 1988; Bar-Shalom, Li, Kirubarajan 11.6.6).

Per frame:
  1. mixing: each mode starts from the mixture of all modes' estimates, weighted by the
     probability that the neighbour was in that mode given that it is now in this one;
  2. each mode's PLKF predicts with its own Q, the observer's own motion taken out as in
     plkf.predict_relative_state;
  3. each mode updates with the same pseudo-measurement (R at the combined estimate's
     range, as the single PLKF does); the modes' innovation likelihoods N(y; 0, S)
     reweigh the mode probabilities;
  4. the output (position, velocity, covariance) is the moment-matched mixture.
Switching is a continuous-time Markov chain: a mode is left at `switch_rate_hz`, for any
other mode with equal probability, so the transition matrix follows dt from the stamps.
The default modes take their Q from the simulator's measured dynamics above; the jump
mode's 0.3 m^2/s^3 is a velocity std of 0.1 m/s over one 30 Hz frame.

Caveat: every mode's position noise is small, so the IMM relies on the odometry's yaw rate
being the one measured.  Fed the commanded yaw rate of a robot whose heading is disturbed
(0.3 rad/sqrt(s), unmeasured: 0.055 rad per frame), it lost its tracks 110 times in 120
frames of one robot's view; the paper's PLKF, whose sigma_p^2 = 0.05 m^2/s absorbs such
turns, started 2 tracks.  sim_node's odometry carries the measured yaw rate, but odometry
and detections come on two topics, and a frame handled before its odometry turns with a
yaw rate a frame late: 652 tracks in 20 s.  PLKFParams.sigma_yaw2 (the odometry's yaw-rate
error density) puts that error into Q: at 0.18 rad^2/s (twice the disturbance's 0.09), 4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cbc_sim.errors import ConfigError, require_range

from .plkf import PLKF, PLKFParams, innovation, measurement_bias_m, measurement_model, state_bias_jacobian


@dataclass(frozen=True)
class MotionMode:
    name: str
    sigma_p2: float          # position process noise density, m^2/s
    sigma_v2: float          # velocity process noise density, m^2/s^3


DEFAULT_MODES = (MotionMode("steady", 1e-6, 1e-5), MotionMode("wander", 1e-5, 5e-3), MotionMode("jump", 1e-4, 0.3))


@dataclass(frozen=True)
class IMMParams:
    modes: tuple = DEFAULT_MODES
    switch_rate_hz: float = 0.5      # rate of leaving a mode, 1/s

    def validate(self) -> "IMMParams":
        if len(self.modes) < 2:
            raise ConfigError("imm.modes", len(self.modes), "at least 2 motion modes (one is the plain PLKF)")
        for k, mode in enumerate(self.modes):
            require_range(f"imm.modes[{k}].sigma_p2", mode.sigma_p2, 0.0, lo_open=True)
            require_range(f"imm.modes[{k}].sigma_v2", mode.sigma_v2, 0.0, lo_open=True)
        require_range("imm.switch_rate_hz", self.switch_rate_hz, 0.0, lo_open=True)
        return self

    @classmethod
    def from_lists(cls, sigma_p2: list, sigma_v2: list, switch_rate_hz: float) -> "IMMParams":
        """Modes from parallel lists of noise densities (the node's array parameters)."""
        if len(sigma_p2) != len(sigma_v2):
            raise ConfigError("imm_sigma_p2", list(sigma_p2),
                              f"as many values as imm_sigma_v2 ({len(sigma_v2)}): one pair per motion mode")
        modes = tuple(MotionMode(f"mode_{k}", float(p), float(v)) for k, (p, v) in enumerate(zip(sigma_p2, sigma_v2)))
        return cls(modes, float(switch_rate_hz)).validate()


def transition_matrix(n_modes: int, switch_rate_hz: float, dt_s: float) -> np.ndarray:
    """M[i, j] = P(mode j at t + dt | mode i at t) for a chain that leaves each mode at
    switch_rate_hz, for the others with equal probability."""
    leave = 1.0 - np.exp(-switch_rate_hz * dt_s)
    off = np.full((n_modes, n_modes), leave / (n_modes - 1))
    np.fill_diagonal(off, 1.0 - leave)
    return off


def moment_match(weights: np.ndarray, xs: np.ndarray, Ps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, P) of the Gaussian mixture sum_k weights[k] N(xs[k], Ps[k]): the mean, and the
    weighted covariances plus the spread of the means around it."""
    x = weights @ xs
    d = xs - x
    return x, np.einsum("k,kij->ij", weights, Ps + d[:, :, None] * d[:, None, :])


class IMMPLKF:
    """One neighbour's IMM filter; the same interface as plkf.PLKF."""

    def __init__(self, bearing: np.ndarray, theta: float, params: PLKFParams, imm: IMMParams) -> None:
        self.params, self.imm = params, imm
        self.modes = [PLKF(bearing, theta, replace(params, sigma_p2=m.sigma_p2, sigma_v2=m.sigma_v2))
                      for m in imm.modes]
        self.mode_probability = np.full(len(self.modes), 1.0 / len(self.modes))
        self._combine()

    def _mode_states(self) -> tuple[np.ndarray, np.ndarray]:
        return np.stack([m.kf.x[:, 0] for m in self.modes]), np.stack([m.kf.P for m in self.modes])

    def _combine(self) -> None:
        self.x, self.P = moment_match(self.mode_probability, *self._mode_states())

    @property
    def position(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Cov([p, v]) (6 x 6; the bias states, if any, left out)."""
        return self.P[:6, :6].copy()

    def predict(self, dt_s: float, yaw_change_rad: float = 0.0, own_velocity_before: np.ndarray | None = None,
                own_velocity: np.ndarray | None = None) -> None:
        """Steps 1 and 2 of the module docstring; arguments as PLKF.predict."""
        M = transition_matrix(len(self.modes), self.imm.switch_rate_hz, dt_s)
        predicted = self.mode_probability @ M                         # P(mode j at t + dt)
        mixing = self.mode_probability[:, None] * M / predicted[None, :]   # [i, j] = P(i before | j now)
        xs, Ps = self._mode_states()
        for j, mode in enumerate(self.modes):
            x0, mode.kf.P = moment_match(mixing[:, j], xs, Ps)
            mode.kf.x = x0.reshape(-1, 1)
            mode.predict(dt_s, yaw_change_rad, own_velocity_before, own_velocity)
        self.mode_probability = predicted
        self._combine()

    def measurement_model(self, bearing: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """(z, R) of a detection, R at the combined estimate's horizontal distance."""
        return measurement_model(self.x, bearing, theta, self.params)

    def innovation(self, z: np.ndarray, R: np.ndarray, capture_age_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(y, S) of the combined estimate (for the tracker's gate); arguments as PLKF.innovation."""
        return innovation(self.x, self.P, z, R, state_bias_jacobian(self.x, self.params), capture_age_s)

    @property
    def measurement_bias_m(self) -> np.ndarray:
        """The combined estimate's angle-bias effect on the pseudo-measurement, J beta (m)."""
        return measurement_bias_m(self.x, self.params)

    def update(self, bearing: np.ndarray, theta: float, capture_age_s: float = 0.0) -> None:
        """Step 3 of the module docstring; arguments as PLKF.update."""
        z, R = self.measurement_model(bearing, theta)
        log_likelihood = np.empty(len(self.modes))
        for k, mode in enumerate(self.modes):
            y, S = mode.correct(z, R, capture_age_s)
            _, logdet = np.linalg.slogdet(S)
            log_likelihood[k] = -0.5 * (y @ np.linalg.solve(S, y) + logdet + 3 * np.log(2 * np.pi))
        log_posterior = np.log(np.maximum(self.mode_probability, 1e-300)) + log_likelihood
        posterior = np.exp(log_posterior - log_posterior.max())       # the largest is 1: no underflow of all
        self.mode_probability = posterior / posterior.sum()
        self._combine()
