"""The attention net's stand-in on true states: which neighbours a policy interacts with, from the
current geometry alone, learned from the same graph labels the policy was trained on.

Why it exists: in oracle mode (cbc_policy.evaluation) the "gvae" selection used to run the
GVAE online on the cloned swarm's own trajectory.  That is circular: a clone that ignores its
leader does not move towards it, so the GVAE, which reads interactions off the motion, infers
no edge to the leader and the clone keeps ignoring it.  Measured (cbc demo's GVAE policy,
5 oracle episodes x 30 s): AE 0.106, TE 0.33 m, AMD 1.12 m with the online GVAE; the very same
policy with the true graph online: 0.064, 0.07 m, 0.88 m.  On the robots the attention net
selects from the current images, never from the clone's motion; this selector does the same
from the current positions, so the oracle row measures the policy and its learned selection,
not a feedback loop.

Model: logistic regression on per-pair features of i's view of j,
    (1, d, 1/d, [rank 0], [rank 1], [rank 2], d / d_nearest),
d the distance (m), rank j's place among i's present neighbours by distance (0 = nearest),
fitted by Newton's method (IRLS) with a small ridge on standardised features.  An edge is set
where the probability exceeds 0.5.  numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FEATURES = ("1", "d", "1/d", "rank0", "rank1", "rank2", "d/d_nearest")
MIN_DISTANCE_M = 0.05


def pair_features(pos: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(features [B, N, N, F], valid [B, N, N]) of every ordered pair i -> j of positions [B, N, 2]
    with presence mask [B, N]; valid: both present and i != j."""
    b, n, _ = pos.shape
    valid = mask[:, :, None] & mask[:, None, :] & ~np.eye(n, dtype=bool)
    d = np.linalg.norm(pos[:, None, :, :] - pos[:, :, None, :], axis=-1)
    d = np.where(valid, np.maximum(d, MIN_DISTANCE_M), np.inf)
    rank = np.argsort(np.argsort(d, axis=-1, kind="stable"), axis=-1)
    nearest = d.min(-1, keepdims=True)
    finite = np.where(valid, d, 1.0)
    feats = np.stack([np.ones_like(finite), finite, 1.0 / finite, rank == 0, rank == 1, rank == 2,
                      finite / np.where(np.isfinite(nearest), nearest, 1.0)], -1).astype(np.float64)
    return feats, valid


@dataclass
class PairSelector:
    coef: np.ndarray            # [F] on standardised features
    mean: np.ndarray            # [F] feature standardisation (the constant's: 0 mean, 1 std)
    std: np.ndarray

    def probability(self, pos: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """[B, N, N] probability that i interacts with j (0 where invalid)."""
        feats, valid = pair_features(pos, mask)
        z = ((feats - self.mean) / self.std) @ self.coef
        return np.where(valid, 1.0 / (1.0 + np.exp(-np.clip(z, -30, 30))), 0.0)

    def __call__(self, pos: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """[B, N, N] bool neighbour sets."""
        return self.probability(pos, mask) > 0.5

    def arrays(self) -> dict:
        return {"selector_coef": self.coef, "selector_mean": self.mean, "selector_std": self.std}

    @staticmethod
    def from_arrays(arrays: dict) -> "PairSelector | None":
        if "selector_coef" not in arrays:
            return None
        return PairSelector(*(np.asarray(arrays[k], np.float64)
                              for k in ("selector_coef", "selector_mean", "selector_std")))


def fit_pair_selector(pos: np.ndarray, mask: np.ndarray, labels: np.ndarray, rows: np.ndarray,
                      ridge: float = 1e-3, iterations: int = 25, max_pairs: int = 400_000,
                      seed: int = 0) -> PairSelector:
    """Fit on steps pos [M, N, 2], mask [M, N], graph labels [M, N, N] bool, for the rows (agents)
    rows [M, N] bool whose selection is learned (the followers)."""
    feats, valid = pair_features(pos, mask)
    use = valid & rows[:, :, None]
    x, y = feats[use], labels[use].astype(np.float64)
    if len(y) == 0:
        raise ValueError("no pair to fit the selector on: no step has a selecting agent and another one present")
    if y.min() == y.max():
        # one class only (a GVAE that turns every edge on, or none): the selector says the same
        constant = np.zeros(len(FEATURES))
        constant[0] = 30.0 if y[0] else -30.0
        return PairSelector(constant, np.zeros(len(FEATURES)), np.ones(len(FEATURES)))
    if len(y) > max_pairs:
        keep = np.random.default_rng(seed).choice(len(y), max_pairs, replace=False)
        x, y = x[keep], y[keep]
    mean, std = x.mean(0), x.std(0)
    mean[0], std[0] = 0.0, 1.0
    std = np.where(std > 1e-9, std, 1.0)
    xs = (x - mean) / std
    coef = np.zeros(xs.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(xs @ coef, -30, 30)))
        w = p * (1 - p)
        hess = xs.T @ (xs * w[:, None]) + ridge * len(y) * np.eye(len(coef))
        step = np.linalg.solve(hess, xs.T @ (y - p) - ridge * len(y) * coef)
        coef += step
        if np.abs(step).max() < 1e-8:
            break
    return PairSelector(coef, mean, std)
