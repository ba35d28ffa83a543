"""The expert: the paper's flocking law for followers, predefined leader paths,
random walkers, and the heading controller shared by all of them.

Everything works on world-frame arrays [B, N, ...]; `expert.heading_command`
turns a desired world velocity into the body-frame command [vx, vy, omega].
"""

from __future__ import annotations

import numpy as np

from .graphs import relative_positions
from .kinematics import wrap_angle, world_to_body
from .params import ExpertParams

CIRCLE, LINE, UTURN = 0, 1, 2


def pair_pulls(pos: np.ndarray, p: ExpertParams) -> np.ndarray:
    """What agent j adds to agent i's flocking velocity when i uses j:
    gain * (1 - k^3/|r_ij|^3) r_ij, world frame [B, N, N, 2] (m/s)."""
    rel = relative_positions(pos)                                        # [B, N, N, 2]
    dist = np.maximum(np.linalg.norm(rel, axis=-1), p.min_distance_m)
    return p.flock_gain * (1.0 - (p.spacing_m / dist) ** 3)[..., None] * rel


def flocking_velocity(pos: np.ndarray, adj: np.ndarray, p: ExpertParams) -> np.ndarray:
    """gain * sum_{j in I_i} (1 - k^3/|r_ij|^3) r_ij, world frame [B, N, 2] (m/s, unclipped)."""
    return np.einsum("bij,bijc->bic", adj.astype(float), pair_pulls(pos, p))


def migration_velocity(pos: np.ndarray, destination: np.ndarray | None, p: ExpertParams) -> np.ndarray:
    """migration_gain * unit(destination - p_i), fading to 0 within 0.2 m of it."""
    if destination is None:
        return np.zeros_like(pos)
    d = np.asarray(destination, dtype=pos.dtype)[None, None, :] - pos
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    return p.migration_gain_mps * d / np.maximum(dist, 1e-9) * np.minimum(1.0, dist / 0.2)


def heading_command(vel_world: np.ndarray, yaw: np.ndarray, p: ExpertParams,
                    max_omega_radps: float) -> np.ndarray:
    """Body-frame command [vx, vy, omega]: translate with vel_world, turn toward it."""
    speed = np.linalg.norm(vel_world, axis=-1)
    target = np.arctan2(vel_world[..., 1], vel_world[..., 0])
    # sin() rather than the wrapped angle: the same equilibrium (facing the motion) without
    # the jump from +max to -max yaw rate at 180 degrees, which no smooth policy can clone.
    omega = np.where(speed > p.min_turn_speed_mps, p.yaw_gain * np.sin(target - yaw), 0.0)
    omega = np.clip(omega, -max_omega_radps, max_omega_radps)
    return np.concatenate([world_to_body(vel_world, yaw), omega[..., None]], axis=-1)


class LeaderPaths:
    """Predefined leader paths, one per simulation: circle, straight line, U-turn.

    Each path is a function of time giving a reference position and velocity.
    circle: centre c, radius R, start angle a0, direction +-1, speed s.
    line:   start p0, heading h, speed s.
    uturn:  straight for `leg_s` seconds along h, a half circle of radius R to the
            left or right, then straight back.
    """

    def __init__(self, pattern: np.ndarray, origin: np.ndarray, heading: np.ndarray,
                 turn_dir: np.ndarray, radius_m: np.ndarray, speed_mps: float, leg_s: np.ndarray):
        self.pattern = pattern.astype(np.int64)           # [B]
        self.origin = origin                               # [B, 2] circle centre or start point
        self.heading = heading                             # [B] rad
        self.turn_dir = turn_dir                           # [B] +1 left (ccw), -1 right
        self.radius_m = radius_m                           # [B]
        self.speed = speed_mps
        self.leg_s = leg_s                                 # [B]
        self.phase_s = np.zeros(len(pattern))              # [B] time offset along the path

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity [B, 2] at time t_s (plus each path's phase)."""
        s, R, h, d = self.speed, self.radius_m, self.heading, self.turn_dir
        t = t_s + self.phase_s                                             # [B]
        u = np.stack([np.cos(h), np.sin(h)], -1)
        left = np.stack([-np.sin(h), np.cos(h)], -1) * d[:, None]
        # circle: origin is the centre, heading the start angle on the circle
        ang = h + d * s * t / R
        c_pos = self.origin + R[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        c_vel = s * d[:, None] * np.stack([-np.sin(ang), np.cos(ang)], -1)
        # line
        l_pos = self.origin + s * t[:, None] * u
        l_vel = s * u
        # U-turn: leg, half circle to the side `turn_dir`, leg back
        t1 = self.leg_s
        t2 = t1 + (np.pi * R / s if s > 0 else 0.0)
        in_leg1, in_turn = t < t1, (t >= t1) & (t < t2)
        end1 = self.origin + s * t1[:, None] * u
        centre = end1 + R[:, None] * left
        rot = d * np.clip(t - t1, 0.0, None) * s / R                      # swept angle, signed
        start_vec = end1 - centre
        turn_pos = centre + np.stack([np.cos(rot) * start_vec[:, 0] - np.sin(rot) * start_vec[:, 1],
                                      np.sin(rot) * start_vec[:, 0] + np.cos(rot) * start_vec[:, 1]], -1)
        turn_vel = s * np.stack([np.cos(h + rot), np.sin(h + rot)], -1)
        end2 = 2 * centre - end1
        u_pos = np.where(in_leg1[:, None], self.origin + s * t[:, None] * u,
                         np.where(in_turn[:, None], turn_pos, end2 - s * (t - t2)[:, None] * u))
        u_vel = np.where(in_leg1[:, None], s * u, np.where(in_turn[:, None], turn_vel, -s * u))
        is_circle, is_line = (self.pattern == CIRCLE)[:, None], (self.pattern == LINE)[:, None]
        pos = np.where(is_circle, c_pos, np.where(is_line, l_pos, u_pos))
        vel = np.where(is_circle, c_vel, np.where(is_line, l_vel, u_vel))
        return pos, vel

    def velocity_command(self, leader_pos: np.ndarray, t_s: float, gain: float) -> np.ndarray:
        """World velocity that tracks the path: v_ref + gain * (p_ref - p)."""
        ref_pos, ref_vel = self.reference(t_s)
        return ref_vel + gain * (ref_pos - leader_pos)


def walker_velocity(heading: np.ndarray, pos: np.ndarray, area_center: np.ndarray,
                    area_half: np.ndarray, rng: np.random.Generator, dt_s: float,
                    p: ExpertParams) -> tuple[np.ndarray, np.ndarray]:
    """Random walkers: heading does a Gaussian random walk; outside their area they
    turn back toward its centre.  Returns (world velocity [B, N, 2], new heading [B, N])."""
    heading = heading + rng.normal(0.0, p.walker_turn_std_radps * np.sqrt(dt_s), heading.shape)
    outside = np.any(np.abs(pos - area_center) > area_half, axis=-1)
    home = np.arctan2(area_center[..., 1] - pos[..., 1], area_center[..., 0] - pos[..., 0])
    heading = np.where(outside, home, wrap_angle(heading))
    vel = p.walker_speed_mps * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return vel, heading
