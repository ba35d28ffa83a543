"""Interaction graphs: who takes whom into its action.

All functions are vectorised over a batch of simulations B and padded agents N:
`pos` is [B, N, 2] (m, world frame), `mask` is [B, N] (agent present).  They
return `adj` bool [B, N, N] with adj[b, i, j] = True when agent i uses agent j
(never on the diagonal, never for absent agents).
"""

from __future__ import annotations

import numpy as np


def relative_positions(pos: np.ndarray) -> np.ndarray:
    """r[b, i, j] = p_j - p_i, [B, N, N, 2]."""
    return pos[:, None, :, :] - pos[:, :, None, :]


def valid_pairs(mask: np.ndarray) -> np.ndarray:
    """Pairs (i, j), i != j, both present: [B, N, N] bool."""
    n = mask.shape[-1]
    return mask[:, :, None] & mask[:, None, :] & ~np.eye(n, dtype=bool)[None]


def range_graph(pos: np.ndarray, mask: np.ndarray, radius_m: float) -> np.ndarray:
    """j is used by i when |p_j - p_i| <= radius_m."""
    dist = np.linalg.norm(relative_positions(pos), axis=-1)
    return valid_pairs(mask) & (dist <= radius_m)


def knn_graph(pos: np.ndarray, mask: np.ndarray, k: int) -> np.ndarray:
    """Each i uses its k nearest present agents (all of them when fewer exist).

    Ties are broken by the lower agent index (stable sort), so the result is
    deterministic.
    """
    valid = valid_pairs(mask)
    dist = np.where(valid, np.linalg.norm(relative_positions(pos), axis=-1), np.inf)
    order = np.argsort(dist, axis=-1, kind="stable")[..., :k]          # [B, N, k]
    adj = np.zeros(dist.shape, dtype=bool)
    np.put_along_axis(adj, order, True, axis=-1)
    return adj & valid


def vision_graph(pos: np.ndarray, mask: np.ndarray, detection_range_m: float,
                 diameter_m: float) -> np.ndarray:
    """Neighbours i can actually see in its omnidirectional view.

    j is seen by i when it is within `detection_range_m` and the line of sight from
    i's centre to j's centre does not pass through a nearer robot k, i.e. not
    (|p_k - p_i| < |p_j - p_i| and the bearing to j lies within k's angular
    half-width asin((diameter/2) / |p_k - p_i|)).  A robot whose centre is hidden
    counts as unseen even if an edge of it shows: a detector cannot place it.
    """
    dist = np.linalg.norm(relative_positions(pos), axis=-1)
    return valid_pairs(mask) & (dist <= detection_range_m) & ~hidden_by_nearer(pos, mask, diameter_m, False)


def hidden_by_nearer(pos: np.ndarray, mask: np.ndarray, diameter_m: float, any_part: bool) -> np.ndarray:
    """[B, N, N]: j is hidden from i by a nearer robot k, at its centre (any_part False: the
    bearing to j lies within k's angular half-width, vision_graph's rule) or in any part
    (any_part True: j's and k's angular extents overlap, so j's box shows less than its
    width and its field angle, the PLKF's range, reads too far)."""
    valid = valid_pairs(mask)
    rel = relative_positions(pos)
    dist = np.linalg.norm(rel, axis=-1)                                   # [B, N, N]
    bearing = np.arctan2(rel[..., 1], rel[..., 0])                        # [B, N, N]
    half_width = np.arcsin(np.clip(0.5 * diameter_m / np.maximum(dist, 1e-9), 0.0, 1.0))
    # Axis 2: target j, axis 3: potential occluder k.
    dphi = bearing[:, :, :, None] - bearing[:, :, None, :]
    dphi = np.abs(np.arctan2(np.sin(dphi), np.cos(dphi)))
    nearer = dist[:, :, None, :] < dist[:, :, :, None]
    reach = half_width[:, :, None, :] + (half_width[:, :, :, None] if any_part else 0.0)
    blocks = valid[:, :, None, :] & nearer & (dphi < reach)
    return valid & blocks.any(axis=-1)


def group_graph(group: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """i uses j when both belong to the same non-zero group (two_groups scenario)."""
    same = (group[:, :, None] == group[:, None, :]) & (group[:, :, None] > 0)
    return valid_pairs(mask) & same


def adjacency_to_edges(adj: np.ndarray) -> np.ndarray:
    """[N, N] 0/1 matrix -> [E, 2] int array of (i, j) edges, row-major order."""
    i, j = np.nonzero(adj)
    return np.stack([i, j], axis=1)


def edges_to_adjacency(edges: np.ndarray, n: int) -> np.ndarray:
    """[E, 2] (i, j) edges -> [N, N] uint8 matrix."""
    adj = np.zeros((n, n), dtype=np.uint8)
    if len(edges):
        edges = np.asarray(edges, dtype=int)
        adj[edges[:, 0], edges[:, 1]] = 1
    return adj
