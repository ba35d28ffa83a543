"""A pairwise interaction law learned from trajectories alone, and exact neighbour-subset search.

Model: each agent's velocity is its neighbours' summed pulls, clipped to the robots' top speed,

    v_i = clip( sum_{j in S_i} w(|r_ij|) r_ij ),   r_ij = p_j - p_i,   w(d) = sum_k c_k phi_k(d),

with the strength w(d) in a small basis phi = (1, d, 1/d, 1/d^2, 1/d^3) of powers of the
distance (attraction far away, repulsion close by, as in force-field models).  Nothing says who
the neighbours S_i are: the fit finds the coefficients c and every row's neighbour subset
together.  Note that the family holds the simulator's own law (c_0 = gain, c_4 = -gain k^3),
so on the project's data this is a model of the right form; on robots that follow another law
it is only an approximation.

Why not gradient descent: alternating "best subset per row" and "least squares for c" (hard EM)
from random coefficients lands in wrong fixed points (measured on the flocking benchmark, 3-agent
sims: 12 of 12 restarts, median residual 0.03-0.1 m/s against 2e-8 at the law).  So the fit is a
consensus search first (RANSAC): solve c from 3 random rows with a random neighbour subset each,
refine the few c that explain the most rows within `tol_mps` by hard EM on the rows they explain,
and keep the one that explains the most after refinement.  Minimal samples come from the sims with the fewest agents, where a guessed subset is
right most often; candidates are scored and refined on sims of up to 6 agents.  Rows that no subset explains (an agent following its own plan, the leader) get no
neighbours: they are the `explained == False` rows of `best_neighbour_subsets`.

Used by the GVAE as its decoder's warm start (gvae.py) and, on its own, as a row of
`cbc bench graph`.  numpy only.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


BASIS = ("1", "d", "1/d", "1/d^2", "1/d^3")
MIN_DISTANCE_M = 0.05            # distances are floored here (two robots never overlap this much)
MAX_SEARCH_AGENTS = 12           # 2^(N-1) subsets per row


def pair_basis(dist_m: np.ndarray) -> np.ndarray:
    """phi_k(d) for every basis function: [..., K]."""
    d = np.maximum(dist_m, MIN_DISTANCE_M)
    return np.stack([np.ones_like(d), d, 1.0 / d, 1.0 / d ** 2, 1.0 / d ** 3], -1)


def pair_features(pos: np.ndarray) -> np.ndarray:
    """phi_k(|r_ij|) r_ij for every ordered pair: [R, N, N, K, 2] from positions [R, N, 2]."""
    rel = pos[:, None, :, :] - pos[:, :, None, :]                      # [R, N, N, 2]: p_j - p_i
    return pair_basis(np.linalg.norm(rel, axis=-1))[..., None] * rel[..., None, :]


def best_neighbour_subsets(pulls: np.ndarray, vel: np.ndarray, present: np.ndarray, max_speed: float,
                           offset: np.ndarray | None = None, tol_mps: float = 1e-3,
                           chunk_rows: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """For every row (one agent at one step), the neighbour subset whose clipped summed pull
    matches its velocity best.

    pulls [R, N, N, 2]: what j adds to i's velocity if i uses j; vel [R, N, 2]; present [R, N];
    offset [R, N, 2]: a velocity every agent adds regardless of neighbours (or None).
    Returns (adjacency [R, N, N] float32 with the best subset of each row that fits within
    tol_mps, zeros elsewhere; residual [R, N] of the best subset, inf for absent agents).
    """
    r_, n = present.shape
    if n > MAX_SEARCH_AGENTS:
        raise ValueError(f"{n} agents: the subset search enumerates 2^(N-1) subsets, at most "
                         f"{MAX_SEARCH_AGENTS} agents")
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=int)   # [N, N-1]
    bits = np.array(list(itertools.product([0.0, 1.0], repeat=n - 1)))                  # [K, N-1]
    rows = np.arange(n)[:, None]
    adj = np.zeros((r_, n, n), np.float32)
    residual = np.full((r_, n), np.inf)
    max_speed2 = max_speed ** 2
    # x and y apart, summed pulls by a matrix product and squared errors compared: the same
    # search as norm(clip_speed(sum) - v) per subset (cbc_sim.kinematics.clip_speed, inlined for the
    # layout), 2.7x faster on 9 agents (it is the pair-law fit's cost: the fit became 2.1x faster).
    for lo in range(0, r_, chunk_rows):
        hi = min(r_, lo + chunk_rows)
        own = pulls[lo:hi][:, rows, others]                                             # [r, N, N-1, 2]
        ux, uy = own[..., 0] @ bits.T, own[..., 1] @ bits.T                             # [r, N, K]
        if offset is not None:
            ux, uy = ux + offset[lo:hi, :, None, 0], uy + offset[lo:hi, :, None, 1]
        speed2 = ux * ux + uy * uy
        fast = speed2 > max_speed2
        scale = np.sqrt(max_speed2 / np.where(fast, speed2, max_speed2))           # clip_speed's factor
        ex, ey = ux * scale - vel[lo:hi, :, None, 0], uy * scale - vel[lo:hi, :, None, 1]
        err2 = ex * ex + ey * ey
        slot_ok = present[lo:hi, :, None] & present[lo:hi][:, others]                    # [r, N, N-1]
        blocked = (~slot_ok).astype(np.float64) @ bits.T                                 # absent slots used
        err2[blocked > 0] = np.inf
        best = err2.argmin(-1)
        res = np.sqrt(np.take_along_axis(err2, best[..., None], -1)[..., 0])
        chosen = bits[best] * (res <= tol_mps)[..., None]
        block = np.zeros((hi - lo, n, n), np.float32)
        np.put_along_axis(block, np.broadcast_to(others, chosen.shape), chosen, axis=-1)
        adj[lo:hi] = block * present[lo:hi, :, None]
        residual[lo:hi] = np.where(present[lo:hi], res, np.inf)
    return adj, residual


def _pulls(feat: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """sum_k c_k phi_k(|r_ij|) r_ij [R, N, N, 2] from pair features [R, N, N, K, 2]."""
    return np.einsum("rnmkc,k->rnmc", feat, coef)


@dataclass
class PairLaw:
    coef: np.ndarray                 # [K] basis coefficients (1/s and powers of m)
    max_speed_mps: float             # the speed clip (largest speed seen in the data)
    tol_mps: float                   # a row is explained when its residual is below this
    inlier_fraction: float = 0.0     # of the moving rows the fit was scored on

    def pulls(self, pos: np.ndarray) -> np.ndarray:
        """w(|r_ij|) r_ij [R, N, N, 2] from positions [R, N, 2]."""
        return _pulls(pair_features(pos), self.coef)

    def neighbours(self, pos: np.ndarray, vel: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Graph [S, T, N, N] and explained rows [S, T, N] of trajectories (pos, vel [S, T, N, 2])."""
        s_, t_, n, _ = pos.shape
        p = pos.reshape(-1, n, 2).astype(np.float64)
        present = np.repeat(mask, t_, axis=0)
        adj, res = best_neighbour_subsets(self.pulls(p), vel.reshape(-1, n, 2).astype(np.float64), present,
                                          self.max_speed_mps, tol_mps=self.tol_mps)
        return adj.reshape(s_, t_, n, n), (res <= self.tol_mps).reshape(s_, t_, n)

    def to_dict(self) -> dict:
        return {"basis": list(BASIS), "coef": [float(c) for c in self.coef], "max_speed_mps": self.max_speed_mps,
                "tol_mps": self.tol_mps, "inlier_fraction": self.inlier_fraction}


@dataclass
class _Rows:
    feat: np.ndarray         # [R, N, N, K, 2]
    vel: np.ndarray          # [R, N, 2]
    present: np.ndarray      # [R, N]


def _rows(pos: np.ndarray, vel: np.ndarray, mask: np.ndarray, sims: np.ndarray) -> _Rows:
    t_ = pos.shape[1]
    n = int(mask[sims].sum(1).max())           # agents are a prefix of the slots
    p = pos[sims][:, :, :n].reshape(-1, n, 2).astype(np.float64)
    return _Rows(pair_features(p), vel[sims][:, :, :n].reshape(-1, n, 2).astype(np.float64),
                 np.repeat(mask[sims][:, :n], t_, axis=0))


def _informative(rows: _Rows, max_speed: float) -> np.ndarray:
    """Rows that say something about w(d): moving (a still agent is fitted by the empty set)
    and below the clip (a clipped one only by its direction)."""
    speed = np.linalg.norm(rows.vel, axis=-1)
    return rows.present & (speed > 0.05 * max_speed) & (speed < 0.97 * max_speed)


def _search(rows: _Rows, coef: np.ndarray, max_speed: float, tol: float):
    return best_neighbour_subsets(_pulls(rows.feat, coef), rows.vel, rows.present, max_speed, tol_mps=tol)


def _least_squares(rows: _Rows, adj: np.ndarray, use: np.ndarray) -> np.ndarray:
    """c minimising sum over the `use` rows of |sum_j adj_ij phi(d_ij) r_ij c - v_i|^2."""
    a = np.einsum("rnm,rnmkc->rnck", adj, rows.feat)[use]               # [M, 2, K]
    coef, *_ = np.linalg.lstsq(a.reshape(-1, a.shape[-1]), rows.vel[use].reshape(-1), rcond=None)
    return coef


def fit_pair_law(pos: np.ndarray, vel: np.ndarray, mask: np.ndarray, seed: int = 0, trials: int = 2000,
                 score_rows: int = 800, refine_candidates: int = 5, tol_fraction: float = 0.005,
                 refine_iterations: int = 10, refine_sims: int = 400) -> PairLaw:
    """Fit w(d) and the speed clip from trajectories pos, vel [S, T, N, 2] (m, m/s), mask [S, N].

    tol_fraction: a row is explained when its residual is below this fraction of the top speed.
    """
    if pos.ndim != 4 or pos.shape != vel.shape or mask.shape != (pos.shape[0], pos.shape[2]):
        raise ValueError(f"pos and vel must be [S, T, N, 2] and mask [S, N]; got {pos.shape}, {vel.shape}, "
                         f"{mask.shape}")
    rng = np.random.default_rng(seed)
    speed = np.linalg.norm(vel, axis=-1)
    present = np.broadcast_to(mask[:, None, :], speed.shape)
    max_speed = float(speed[present].max())
    tol = tol_fraction * max_speed
    counts = mask.sum(1)
    fewest = np.nonzero(counts == counts[counts >= 2].min())[0][:refine_sims]
    rows = _rows(pos, vel, mask, fewest)                  # minimal samples come from here
    # Candidates are scored and refined on sims of up to 6 agents: over the narrow range of
    # distances in a few small sims, the distance powers are nearly collinear and wrong laws
    # explain as many rows as the right one (measured on a 32-sim dataset with three 3-agent sims).
    wide = _rows(pos, vel, mask, np.nonzero((counts >= 2) & (counts <= max(6, counts[fewest[0]])))[0][:refine_sims])
    informative, wide_informative = _informative(rows, max_speed), _informative(wide, max_speed)
    candidates = np.argwhere(informative)
    if len(candidates) < 3:
        raise ValueError("fewer than 3 moving rows below the top speed: nothing to fit a pair law on")
    scored = rng.choice(len(wide.vel), min(score_rows, len(wide.vel)), replace=False)
    score_set = _Rows(wide.feat[scored], wide.vel[scored], wide.present[scored])
    moving = wide_informative[scored]

    def explained_fraction(coef: np.ndarray) -> float:
        adj, res = _search(score_set, coef, max_speed, tol)
        return float(((res <= tol) & (adj.sum(-1) > 0))[moving].mean())

    def refined(coef: np.ndarray) -> np.ndarray:           # hard EM from a consensus
        for _ in range(refine_iterations):
            adj, res = _search(wide, coef, max_speed, tol)
            use = wide_informative & (res <= tol) & (adj.sum(-1) > 0)
            if use.sum() < 3:
                break
            coef = _least_squares(wide, adj, use)
        return coef

    found = []                                             # (fraction, coef) of every trial
    for _ in range(trials):
        eqs, targets = [], []
        for r, i in candidates[rng.choice(len(candidates), 3, replace=False)]:
            slots = np.nonzero(rows.present[r] & (np.arange(rows.present.shape[1]) != i))[0]
            subset = slots[rng.random(len(slots)) < 0.5]
            if len(subset) == 0:
                subset = slots[rng.integers(len(slots), size=1)]
            eqs.append(rows.feat[r, i, subset].sum(0).T)                   # [2, K]
            targets.append(rows.vel[r, i])
        coef, *_ = np.linalg.lstsq(np.concatenate(eqs), np.concatenate(targets), rcond=None)
        found.append((explained_fraction(coef), coef))
    # Refine the best few and keep the best refined one: a wrong law can explain as many rows
    # as the right one before refinement (slow rows fit many laws), but not after it.
    found.sort(key=lambda fc: -fc[0])
    finals = [refined(coef) for _, coef in found[:refine_candidates]]
    scores = [explained_fraction(coef) for coef in finals]
    coef, fraction = finals[int(np.argmax(scores))], float(max(scores))
    return PairLaw(coef=coef, max_speed_mps=max_speed, tol_mps=tol, inlier_fraction=fraction)
