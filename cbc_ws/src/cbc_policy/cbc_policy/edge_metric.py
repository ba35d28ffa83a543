"""The one edge metric every graph-inference method is scored with.

Positive = "interaction". True/false positives and negatives are counted over every
(simulation, step, i != j) with both agents present, pooled over the split, and
precision, recall and F1 computed from the pooled counts.  Score-based methods get
one threshold rule: the threshold that maximises pooled F1 on the validation split
(`best_threshold`), then applied unchanged to the test split.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class EdgeCounts:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __add__(self, other: "EdgeCounts") -> "EdgeCounts":
        return EdgeCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn, self.tn + other.tn)

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    def as_dict(self) -> dict:
        return {**asdict(self), "precision": self.precision, "recall": self.recall, "f1": self.f1}


def valid_edge_mask(mask: np.ndarray, n_steps: int) -> np.ndarray:
    """[S, T, N, N] bool: both agents present and i != j."""
    n = mask.shape[1]
    pair = mask[:, :, None] & mask[:, None, :] & ~np.eye(n, dtype=bool)[None]
    return np.broadcast_to(pair[:, None], (mask.shape[0], n_steps, n, n))


def count_edges(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> EdgeCounts:
    """pred, truth: [S, T, N, N] (bool/0-1); mask: [S, N] agents present."""
    pred = np.asarray(pred).astype(bool)
    truth = np.asarray(truth).astype(bool)
    valid = valid_edge_mask(np.asarray(mask, bool), truth.shape[1])
    p, t = pred[valid], truth[valid]
    tp = int(np.count_nonzero(p & t))
    fp = int(np.count_nonzero(p & ~t))
    fn = int(np.count_nonzero(~p & t))
    return EdgeCounts(tp, fp, fn, int(p.size) - tp - fp - fn)


def counts_by_agent_number(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> dict:
    """{N: EdgeCounts} over the simulations with N agents present."""
    n_agents = np.asarray(mask, bool).sum(1)
    return {int(n): count_edges(pred[n_agents == n], truth[n_agents == n], mask[n_agents == n])
            for n in np.unique(n_agents)}


def best_threshold(scores: np.ndarray, truth: np.ndarray, mask: np.ndarray, n_candidates: int = 200) -> float:
    """Threshold on `scores` maximising pooled F1 (use on the validation split only)."""
    valid = valid_edge_mask(np.asarray(mask, bool), truth.shape[1])
    s = np.asarray(scores, np.float64)[valid]
    t = np.asarray(truth).astype(bool)[valid]
    if s.size == 0:
        return 0.5
    order = np.argsort(-s, kind="stable")
    s_sorted, t_sorted = s[order], t[order]
    tp = np.cumsum(t_sorted)
    fp = np.cumsum(~t_sorted)
    pos = t.sum()
    f1 = 2 * tp / np.maximum(tp + fp + pos, 1)
    # Only cut between distinct score values.
    distinct = np.r_[s_sorted[1:] != s_sorted[:-1], True]
    best = int(np.argmax(np.where(distinct, f1, -1)))
    nxt = s_sorted[best + 1] if best + 1 < len(s_sorted) else s_sorted[best] - 1.0
    return float(0.5 * (s_sorted[best] + nxt))
