"""Closed-loop evaluation with the full perception chain (`cbc policy eval --mode perception`).

Every episode is a real run of the nodes: `cbc launch --mode cloned --lockstep` (sim_node
and, per follower, stitcher -> detector -> attention -> estimator -> controller), with
the policy's own selection made online by the chain (cbc_policy.launcher.selection_params:
the attention net for gvae and truth, every detection for vision, the range or K-nearest
rule on the PLKF estimates for range and knn), recorded to a bag.  The metrics come from
the bag's ground truth, with the definitions of oracle mode (cbc_policy.evaluation):

  AE   per follower step |applied command - expert command in the same state|: the
       expert's recomputed from the recorded positions, headings and true graph
       (cbc_sim.scenarios.follower_velocity, body_command), the applied one read from the
       next state (its velocity in the body frame of this step, and its yaw rate);
  TE   the followers' mean distance to an expert run of the same world (SimWorld with the
       episode's seed: the same start, leader path and random draws);
  AMD, collisions, divergence: group I's mean pairwise distance, closest pair, spread.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbc_sim.errors import CbcError, InputError
from cbc_sim.kinematics import world_to_body
from cbc_sim.params import SimParams, world_params
from cbc_sim.scenarios import body_command, follower_velocity
from cbc_sim.sim_world import SimWorld

from .evaluation import COLLISION_M, DIVERGENCE_M, EpisodeMetrics, closest_pair_m

RECORD_TOPICS = "/swarm/ground_truth,/robot_*/neighbors"


def ground_truth_series(bag: Path) -> dict:
    """Stacked ground truth of a bag, one row per sim step (header stamps, duplicates dropped):
    stamp_ns [T], pos [T, N, 2], yaw [T, N], vel [T, N, 2], omega [T, N], adj [T, N, N], group [N]."""
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import stamp_to_ns, swarm_state_arrays
    rows = {}
    reader = open_bag(bag)
    for _, _, msg in read_messages(reader, ["/swarm/ground_truth"]):
        rows[stamp_to_ns(msg.header.stamp)] = swarm_state_arrays(msg)
    reader.close()
    if len(rows) < 2:
        raise InputError(bag, "/swarm/ground_truth", f"{len(rows)} ground-truth messages; a closed-loop run needs more")
    stamps = sorted(rows)
    first = rows[stamps[0]]
    if first["adj"] is None:
        raise InputError(bag, "/swarm/ground_truth", "no true interaction graph (needed for the expert's command)")
    return {"stamp_ns": np.array(stamps), "group": first["group"],
            **{k: np.array([rows[t][k] for t in stamps]) for k in ("pos", "yaw", "vel", "omega", "adj")}}


def action_errors(gt: dict, follower: np.ndarray, sim: SimParams) -> np.ndarray:
    """[T-1, F] |applied - expert| (body-frame [vx, vy, omega]) of the followers at each step."""
    expert = body_command(follower_velocity(gt["pos"], gt["adj"].astype(bool), sim), gt["yaw"], sim)[:-1]
    applied = np.concatenate([world_to_body(gt["vel"][1:], gt["yaw"][:-1]), gt["omega"][1:, :, None]], -1)
    return np.linalg.norm(applied - expert, axis=-1)[:, follower]


def expert_run(sim: SimParams, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions [steps, N, 2] of the expert swarm of the same world, followers [N] bool)."""
    world = SimWorld(sim, seed)
    out = [world.swarm.pos[0].copy()]
    for _ in range(steps - 1):
        world.step()
        out.append(world.swarm.pos[0].copy())
    return np.array(out), world.followers()


def episode_metrics(bag: Path, sim: SimParams, seed: int) -> dict:
    """AE, TE, AMD, collision and divergence figures of one recorded closed-loop episode."""
    gt = ground_truth_series(bag)
    step = np.round(gt["stamp_ns"] / (sim.dt_s * 1e9)).astype(int)
    if (np.diff(step) != 1).any():
        raise InputError(bag, "/swarm/ground_truth", "not one message per sim step (a lost message or another dt)")
    expert, follower = expert_run(sim, seed, step[-1] + 1)
    if len(follower) != gt["pos"].shape[1]:
        raise InputError(bag, "/swarm/ground_truth", f"{gt['pos'].shape[1]} robots, the scenario has {len(follower)}")
    expert = expert[step]
    te = np.linalg.norm(gt["pos"] - expert, axis=-1)[:, follower]
    g1 = gt["group"] == 1
    iu = np.triu_indices(int(g1.sum()), 1)
    p = gt["pos"][:, g1]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)[:, iu[0], iu[1]]
    closest = closest_pair_m(gt["pos"])
    return {"ae": float(action_errors(gt, follower, sim).mean()), "te": float(te.mean()), "amd": float(d.mean()),
            "collisions": int((closest < COLLISION_M).sum()), "collisions_group_one": int((d.min(1) < COLLISION_M).sum()),
            "expert_collisions": int((closest_pair_m(expert) < COLLISION_M).sum()),
            "diverged": bool(d.max() > DIVERGENCE_M), "group_distance": d.mean(1), "min_distance": closest}


def evaluate_perception(policy_path: Path, selection: str, episodes: int, duration_s: float, seed: int,
                        out: Path, robots: int = 5, models: dict | None = None) -> EpisodeMetrics:
    """Run `episodes` closed-loop episodes of two_groups through the nodes; metrics per episode."""
    from .launcher import main as launch
    sim = world_params("two_groups", robots).validate()       # the world sim_node builds
    rows = []
    for e in range(episodes):
        bag = out / f"{selection}_episode{e}"
        argv = ["--robots", str(robots), "--scenario", "two_groups", "--mode", "cloned", "--lockstep",
                "--duration", str(duration_s), "--seed", str(seed + e), "--selection", selection,
                "--policy", str(policy_path), "--record", str(bag), "--record-topics", RECORD_TOPICS,
                "--run-dir", str(out / "launch")]
        for key, path in (models or {}).items():
            argv += [f"--{key}", str(path)]
        code = launch(argv)
        if code != 0:
            raise CbcError(f"cbc launch {' '.join(argv)} exited with {code} (its logs are under {out / 'launch'})")
        rows.append(episode_metrics(bag, sim, seed + e))
    t = min(len(r["group_distance"]) for r in rows)
    return EpisodeMetrics(np.array([r["ae"] for r in rows]), np.array([r["te"] for r in rows]),
                          np.array([r["amd"] for r in rows]), np.array([r["collisions"] for r in rows]),
                          np.array([r["collisions_group_one"] for r in rows]),
                          np.array([r["expert_collisions"] for r in rows]),
                          np.array([r["diverged"] for r in rows]),
                          np.array([r["group_distance"][:t] for r in rows]),
                          np.array([r["min_distance"][:t] for r in rows]))
