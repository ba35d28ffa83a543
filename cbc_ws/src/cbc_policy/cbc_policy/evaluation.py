"""Closed-loop evaluation of cloned policies in the simulator (oracle mode).

Episodes of `two_groups` (or `flocking`) run twice from the same start and seed: once
with the expert, once with the followers driven by the cloned policy, whose
neighbours are selected online by the same method it was trained with, on the true
states (oracle: no perception); for "gvae" that is the policy's selector, fitted to the
GVAE graph of its training data from the current geometry, as the attention net is from the
current images (cbc_policy.selector says why not the GVAE itself).  Leaders keep their
path and walkers wander identically in both runs.  Per episode:

  AE   mean over follower steps of |pi_hat(s) - pi(s)| (L2 norm of the action error,
       [vx, vy, omega] in m/s and rad/s), pi(s) the expert's action in the cloned
       swarm's own state;
  TE   mean over the run of the followers' position distance (m) between the cloned
       and the expert swarm;
  AMD  average mutual distance within group I (m; desired 0.8 m);
  collisions  steps at which any two robots are closer than COLLISION_M (their
       diameter, 0.3 m: bodies touch); also counted inside group I alone and, as a
       reference, for the expert swarm itself (nobody avoids the other group, so the
       expert's group I and walkers can touch too);
  divergence  whether two members of group I are ever farther apart than DIVERGENCE_M
       (3 m, the detection range: beyond it they can no longer see each other).
The expert swarm's own AMD and divergence from the same start are given beside them.  In
`flocking` group I is the whole swarm, and the range rule never gathers robots that start beyond
its radius: started in the datasets' 6-m square the expert itself diverges in 99% of 30-s
episodes (5 robots, 200 episodes; AMD 3.14 m).  The evaluation therefore starts its flocking
swarm in a FLOCKING_START_AREA_M square, where the expert holds together (1% diverge, AMD
0.86 +- 0.09 m; 3 m: 39%, 2.5 m: 7%), so that AMD and divergence say something there too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cbc_sim.kinematics import clip_command, rotate
from cbc_sim.params import FOLLOWER, SimParams, world_params
from cbc_sim.scenarios import make_swarm

from .cloning import SELECTIONS
from .policy import PolicyWeights, batch_features

COLLISION_M = 0.3
DIVERGENCE_M = 3.0
DESIRED_M = 0.8
FLOCKING_START_AREA_M = 2.0   # side of the flocking evaluation's start square (docstring)
FLOCKING_RULES = ("range",)   # the graph rule of the flocking evaluation's expert


@dataclass
class EpisodeMetrics:
    ae: np.ndarray            # [E]
    te: np.ndarray            # [E]
    amd: np.ndarray           # [E]
    collisions: np.ndarray    # [E] steps with a collision (any two robots)
    collisions_group_one: np.ndarray  # [E] steps with a collision inside group I
    expert_collisions: np.ndarray     # [E] the same count for the expert swarm from the same start
    diverged: np.ndarray      # [E] bool
    group_distance: np.ndarray  # [E, T] mean pairwise distance in group I over time
    min_distance: np.ndarray  # [E, T] smallest pairwise distance over time
    selection: list | None = None  # [E] perception mode: the chain's selection_counts per episode
    expert_amd: np.ndarray | None = None       # [E] group I's AMD of the expert swarm from the same start, m
    expert_diverged: np.ndarray | None = None  # [E] bool, the same divergence test on the expert swarm


def evaluation_world(scenario: str, robots: int = 5, flocking_area_m: float = FLOCKING_START_AREA_M) -> SimParams:
    """The evaluation's world, the same in oracle and perception mode (where sim_node builds it
    from `cbc launch --rules --area`): two_groups as the robots run it, or flocking under the
    FLOCKING_RULES started in a `flocking_area_m` square."""
    if scenario == "flocking":
        return world_params(scenario, robots, rules=FLOCKING_RULES, area_m=flocking_area_m).validate()
    return world_params(scenario, robots).validate()


def group_one_mask(group: np.ndarray) -> np.ndarray:
    """[N] bool: the robots of group I by their group codes [N] (cbc_sim.scenarios.Swarm.group);
    a world without groups (flocking) is one group."""
    group = np.asarray(group)
    return group == 1 if group.any() else np.ones(len(group), bool)


def paired_comparison(ours: EpisodeMetrics, other: EpisodeMetrics) -> dict:
    """Ours against another selection episode by episode: every selection runs the same seeded
    starts, so the per-episode difference removes what the start contributes to both, which the
    mean +- std of each alone cannot. For AE, TE and AMD's distance from DESIRED_M: the mean of
    (other - ours), positive where ours is lower, its standard error, and the episodes in which
    ours is lower."""
    if len(ours.ae) != len(other.ae):
        raise ValueError(f"paired comparison needs the same episodes: {len(ours.ae)} against {len(other.ae)}")
    figures = {}
    for key, mine, theirs in (("AE", ours.ae, other.ae), ("TE_m", ours.te, other.te),
                              ("AMD_error_m", np.abs(ours.amd - DESIRED_M), np.abs(other.amd - DESIRED_M))):
        diff = np.asarray(theirs, float) - np.asarray(mine, float)
        stderr = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
        figures[key] = {"other_minus_ours": float(diff.mean()), "stderr": stderr,
                        "ours_lower": int((diff > 0).sum()), "episodes": int(len(diff))}
    return figures


def pair_distances_m(pos: np.ndarray) -> np.ndarray:
    """[B, M (M - 1) / 2] distances (m) between every two of the M robots of positions [B, M, 2]."""
    iu = np.triu_indices(pos.shape[1], 1)
    return np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)[:, iu[0], iu[1]]


def closest_pair_m(pos: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """[B] smallest distance (m) between two present robots of positions [B, N, 2]."""
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(pos.shape[1]) * 1e9
    if mask is not None:
        d = np.where(mask[:, :, None] & mask[:, None, :], d, 1e9)
    return d.min(axis=(1, 2))


@dataclass
class Spacing:
    """The swarm's spacing (m) at K snapshots (the steps of one run, or the episodes of a batch
    at one step), each [K]."""
    group_mean_m: np.ndarray     # group I's mean pair distance: its AMD
    group_max_m: np.ndarray      # group I's widest pair: divergence beyond DIVERGENCE_M
    group_min_m: np.ndarray      # group I's closest pair: collisions inside group I
    closest_m: np.ndarray        # the closest two present robots of the swarm: collisions

    @property
    def diverged(self) -> bool:
        return bool(self.group_max_m.max() > DIVERGENCE_M)


def spacing(pos: np.ndarray, group_one: np.ndarray, mask: np.ndarray | None = None) -> Spacing:
    """Spacing of positions [K, N, 2] with group I's robots `group_one` [N] (group_one_mask) and
    the present robots `mask` [K, N] (all when None). One function for the oracle evaluation and
    the recorded episodes (perception_eval.episode_metrics, pipeline.closed_loop_metrics)."""
    d = pair_distances_m(pos[:, group_one])
    return Spacing(d.mean(1), d.max(1), d.min(1), closest_pair_m(pos, mask))


def online_selection(swarm, selection: str, sim: SimParams, gvae=None, selector=None) -> np.ndarray:
    """Neighbour sets [B, N, N] of followers chosen online on the true states; "gvae" with the
    policy's own selector (cbc_policy.selector) when it has one, else the GVAE run online."""
    from cbc_sim.graphs import knn_graph, range_graph, vision_graph
    if selection == "truth":
        g = swarm.graph()
    elif selection == "range":
        g = range_graph(swarm.pos, swarm.mask, sim.graph.radius_m)
    elif selection == "knn":
        g = knn_graph(swarm.pos, swarm.mask, sim.graph.k_nearest)
    elif selection == "vision":
        g = vision_graph(swarm.pos, swarm.mask, sim.graph.detection_range_m, sim.robot.diameter_m)
    elif selection == "gvae" and selector is not None:
        g = selector(swarm.pos, swarm.mask)
    elif selection == "gvae":
        g = gvae.current()
    else:
        raise ValueError(selection)
    return g & (swarm.role == FOLLOWER)[:, :, None]


class OnlineGVAE:
    """The GVAE applied causally: every `stride` steps, its posterior for the last step of
    the most recent `window` model steps of the (cloned) swarm's trajectory."""

    def __init__(self, ckpt, sim_dt: float, window: int = 16) -> None:
        from .graph_training import model_from_checkpoint
        self.model, ck = model_from_checkpoint(ckpt)
        dt = ck.get("meta", {}).get("dt_s") or sim_dt
        self.stride = max(1, int(round(dt / sim_dt)))
        self.window = window
        self.history = []
        self.graph = None
        self.k = 0

    def observe(self, pos: np.ndarray, vel: np.ndarray, mask: np.ndarray) -> None:
        import torch
        if self.k % self.stride == 0:
            self.history.append(np.concatenate([pos, vel], -1).astype(np.float32))
            self.history = self.history[-self.window:]
            if len(self.history) >= 2:
                x = torch.from_numpy(np.stack(self.history, 1))
                prob = self.model.edge_probability(x, torch.from_numpy(mask))[:, -1].numpy()
                self.graph = prob > 0.5
            else:
                self.graph = np.zeros(pos.shape[:2] + (pos.shape[1],), bool)
        self.k += 1

    def current(self) -> np.ndarray:
        return self.graph


def policy_actions(policy: PolicyWeights, swarm, selected: np.ndarray) -> np.ndarray:
    """Body-frame commands [B, N, 3] of every robot from the policy (0 where no neighbour)."""
    b, n = swarm.pos.shape[:2]
    rel_p = rotate(swarm.pos[:, None, :, :] - swarm.pos[:, :, None, :], -swarm.yaw[:, :, None])
    vel_j = np.broadcast_to(swarm.vel[:, None, :, :], (b, n, n, 2))
    rel_v = rotate(vel_j, -swarm.yaw[:, :, None])
    sel = selected & ~np.eye(n, dtype=bool)
    out = np.zeros((b * n, 3))
    feats, idx = batch_features(rel_p.reshape(-1, n, 2), rel_v.reshape(-1, n, 2), sel.reshape(-1, n), policy.n_max)
    if len(idx):
        out[idx] = policy(feats)
    return out.reshape(b, n, 3)


def evaluate(policy: PolicyWeights, selection: str, sim: SimParams, episodes: int, duration_s: float,
             seed: int = 0, gvae_ckpt=None) -> EpisodeMetrics:
    if selection not in SELECTIONS:
        raise ValueError(selection)
    sim.validate()
    expert = make_swarm(sim, episodes, np.random.default_rng(seed))
    clone = make_swarm(sim, episodes, np.random.default_rng(seed))
    # a policy with its own selector needs no GVAE online; older gvae policies run it on the clone
    # (circular: see cbc_policy.selector)
    gvae = OnlineGVAE(gvae_ckpt, sim.dt_s) if selection == "gvae" and policy.selector is None else None
    fol = clone.role == FOLLOWER
    g1 = group_one_mask(clone.group[0])
    steps = int(round(duration_s / sim.dt_s))
    ae, te, gd, gmax, mind, gd_expert, gmax_expert = [], [], [], [], [], [], []
    coll, coll_g1, coll_expert = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    for _ in range(steps):
        cmd_e, _ = expert.expert_command()
        expert_cmd_in_clone, _ = clone.expert_command()
        if gvae is not None:
            gvae.observe(clone.pos, clone.vel, clone.mask)
        sel = online_selection(clone, selection, sim, gvae, policy.selector)
        act = policy_actions(policy, clone, sel)
        cmd_c = np.where(fol[..., None], act, expert_cmd_in_clone)
        cmd_c = clip_command(cmd_c, sim.robot.max_speed_mps, sim.robot.max_omega_radps)
        ae.append(np.where(fol, np.linalg.norm(cmd_c - expert_cmd_in_clone, axis=-1), np.nan))
        te.append(np.where(fol, np.linalg.norm(clone.pos - expert.pos, axis=-1), np.nan))
        now, now_expert = spacing(clone.pos, g1, clone.mask), spacing(expert.pos, g1, expert.mask)
        gd.append(now.group_mean_m)
        gmax.append(now.group_max_m)
        gd_expert.append(now_expert.group_mean_m)
        gmax_expert.append(now_expert.group_max_m)
        mind.append(now.closest_m)
        coll += now.closest_m < COLLISION_M
        coll_g1 += now.group_min_m < COLLISION_M
        coll_expert += now_expert.closest_m < COLLISION_M
        expert.step(cmd_e)
        clone.step(cmd_c)
    gd, mind = np.array(gd).T, np.array(mind).T
    diverged = (np.array(gmax).T > DIVERGENCE_M).any(axis=1)
    return EpisodeMetrics(np.nanmean(np.array(ae), axis=(0, 2)), np.nanmean(np.array(te), axis=(0, 2)),
                          gd.mean(1), coll, coll_g1, coll_expert, diverged, gd, mind,
                          expert_amd=np.array(gd_expert).mean(0),
                          expert_diverged=(np.array(gmax_expert) > DIVERGENCE_M).any(axis=0))
