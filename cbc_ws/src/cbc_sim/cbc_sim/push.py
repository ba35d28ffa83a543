"""Followers pushed off their commanded motion, DART-style (Laskey et al. 2017).

A random velocity disturbance (world frame, Ornstein-Uhlenbeck with std `std_mps` and
correlation time `time_s`) moves the followers' positions after each step.  The expert's
command, and so every stored `vel`/`action`, is untouched: the data shows the expert
recovering from states its own motion would not reach (closer neighbours, a follower off
its place in the group), which is what a cloned policy, or an attention net trained on
such frames, meets when it errs.  It draws from its own random stream, so the rest of the
simulation draws what it draws without it.  Used by `cbc sim dataset --push-std` and
`cbc sim record --push-std`.
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .params import FOLLOWER


def check_push(std_mps: float, time_s: float, std_name: str = "push_std_mps",
               time_name: str = "push_time_s") -> None:
    """Refuse a push that is not a finite std >= 0 and a finite correlation time > 0."""
    if not (std_mps >= 0 and np.isfinite(std_mps)):
        raise ConfigError(std_name, std_mps, "a finite value >= 0 m/s")
    if not (time_s > 0 and np.isfinite(time_s)):
        raise ConfigError(time_name, time_s, "a finite value > 0 s")


class FollowerPush:
    def __init__(self, swarm, std_mps: float, time_s: float, seed) -> None:
        """swarm: the (batched) swarm whose followers are pushed; seed: anything
        numpy.random.default_rng takes (a seed sequence such as [seed, chunk, 1])."""
        self.rng = np.random.default_rng(seed)
        self.std, self.tau = std_mps, time_s
        self.follower = (swarm.role == FOLLOWER) & swarm.mask
        self.v = self.rng.normal(0.0, self.std, swarm.pos.shape) * self.follower[..., None]

    def apply(self, swarm, dt_s: float) -> None:
        swarm.pos += self.v * dt_s
        a = np.exp(-dt_s / self.tau)
        self.v = a * self.v + self.std * np.sqrt(1 - a * a) * self.rng.normal(size=self.v.shape)
        self.v *= self.follower[..., None]
