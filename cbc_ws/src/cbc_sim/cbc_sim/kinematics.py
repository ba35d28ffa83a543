"""Planar holonomic robots: pose (x, y, yaw), command [vx, vy, omega] in the body frame.

Vectorised over any leading batch shape (simulations x agents).
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotate(vec: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate 2-D vectors [..., 2] counter-clockwise by `angle` [...] (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = vec[..., 0], vec[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def interpolate_pose(pos0: np.ndarray, yaw0: np.ndarray, pos1: np.ndarray, yaw1: np.ndarray,
                     w: float) -> tuple[np.ndarray, np.ndarray]:
    """(pos, yaw) the fraction w of the way from pose 0 to pose 1: positions linear, yaw along
    the shorter turn."""
    return pos0 + w * (pos1 - pos0), wrap_angle(yaw0 + w * wrap_angle(yaw1 - yaw0))


def world_to_body(vec_world: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return rotate(vec_world, -yaw)


def body_to_world(vec_body: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return rotate(vec_body, yaw)


def clip_speed(vel: np.ndarray, max_speed_mps: float) -> np.ndarray:
    """Scale planar velocities [..., 2] down to |v| <= max_speed, direction kept."""
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    return vel * np.minimum(1.0, max_speed_mps / np.maximum(speed, 1e-12))


def clip_command(cmd_body: np.ndarray, max_speed_mps: float, max_omega_radps: float) -> np.ndarray:
    """Clip |(vx, vy)| to max_speed (direction kept) and |omega| to max_omega.

    Non-finite commands become zero: a robot never integrates NaN.
    """
    cmd = np.where(np.isfinite(cmd_body), cmd_body, 0.0)
    return np.concatenate([clip_speed(cmd[..., :2], max_speed_mps),
                           np.clip(cmd[..., 2:3], -max_omega_radps, max_omega_radps)], axis=-1)


def integrate(pos: np.ndarray, yaw: np.ndarray, cmd_body: np.ndarray, dt_s: float):
    """One Euler step. Returns (new_pos, new_yaw, world_velocity)."""
    vel_world = body_to_world(cmd_body[..., :2], yaw)
    return pos + vel_world * dt_s, wrap_angle(yaw + cmd_body[..., 2] * dt_s), vel_world
