"""Synthetic camera measurements of neighbours, at the PLKF's noise model.

For a neighbour at body-frame position p (its centre at mid-height, seen from the
camera centre), the bearing is g = p / |p| perturbed by isotropic angular noise of
std sqrt(sigma_mu^2) rad, and the field angle theta = 2 asin((l/2) / |p_xy|) plus
Gaussian noise of std sqrt(sigma_omega^2) rad: exactly what R models.
"""

from __future__ import annotations

import numpy as np

from cbc_sim.camera import subtended_angle_rad

from .plkf import PLKFParams


def true_field_angle(p_body: np.ndarray, diameter_m: float) -> np.ndarray:
    """Field angle (rad) of a neighbour at body-frame position p_body (its horizontal distance)."""
    return subtended_angle_rad(np.linalg.norm(np.asarray(p_body)[..., :2], axis=-1), diameter_m)


def noisy_detection(p_body: np.ndarray, params: PLKFParams, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """(unit bearing [3], field angle rad) of one neighbour at p_body."""
    p = np.asarray(p_body, float)
    g = p / np.linalg.norm(p)
    # Perturb the direction by small rotations about two axes perpendicular to g.
    a = np.cross(g, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(g, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(g, a)
    g = g + rng.normal(0.0, np.sqrt(params.sigma_mu2)) * a + rng.normal(0.0, np.sqrt(params.sigma_mu2)) * b
    theta = float(true_field_angle(p, params.diameter_m) + rng.normal(0.0, np.sqrt(params.sigma_omega2)))
    return g / np.linalg.norm(g), theta
