"""Infer the interaction graph of a recorded bag with a trained graph model.

Trajectories come from /swarm/ground_truth (cbc_msgs/SwarmState) or, when the bag
has no ground truth, from every /robot_<i>/odom.  They are resampled to the time step
the model was trained with, the model's edge probabilities computed over the whole
sequence, and one cbc_msgs/InteractionGraph per resampled step written to
/swarm/inferred_graph (probabilities and hard edges at `threshold`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from cbc_sim.bag import BagWriter, open_bag, read_messages
from cbc_sim.errors import InputError
from cbc_sim.ros_convert import graph_msg, quaternion_to_yaw, stamp_to_ns, swarm_state_arrays

GROUND_TRUTH = "/swarm/ground_truth"
INFERRED_GRAPH = "/swarm/inferred_graph"
ODOM = re.compile(r"^/robot_(\d+)/odom$")
MIN_STEPS = 8


def bag_trajectories(bag: Path) -> dict:
    """{'t_ns' [T], 'ids' [N], 'pos' [T, N, 2], 'vel' [T, N, 2], 'adj' [T, N, N] or None}."""
    reader = open_bag(bag)
    try:
        topics = {c.topic for c in reader.connections}
        if GROUND_TRUTH in topics:
            stamps, pos, vel, adj, ids = [], [], [], [], None
            for _, t, msg in read_messages(reader, [GROUND_TRUTH]):
                a = swarm_state_arrays(msg)
                ids = a["ids"] if ids is None else ids
                if len(a["ids"]) != len(ids) or (a["ids"] != ids).any():
                    raise InputError(bag, GROUND_TRUTH, "the set of robots changes during the bag")
                stamps.append(stamp_to_ns(msg.header.stamp))
                pos.append(a["pos"])
                vel.append(a["vel"])
                adj.append(a["adj"])
            has_adj = all(x is not None for x in adj)
            return {"t_ns": np.array(stamps), "ids": ids, "pos": np.array(pos), "vel": np.array(vel),
                    "adj": np.array(adj) if has_adj else None}
        odom_topics = sorted((t for t in topics if ODOM.match(t)), key=lambda t: int(ODOM.match(t).group(1)))
        if not odom_topics:
            raise InputError(bag, "topics", f"needs {GROUND_TRUTH} or /robot_<i>/odom (has: {', '.join(sorted(topics))})")
        series = {t: [] for t in odom_topics}
        for topic, _, msg in read_messages(reader, odom_topics):
            yaw = quaternion_to_yaw(msg.pose.pose.orientation)
            v_body = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
            c, s = np.cos(yaw), np.sin(yaw)
            series[topic].append((stamp_to_ns(msg.header.stamp), msg.pose.pose.position.x, msg.pose.pose.position.y,
                                  c * v_body[0] - s * v_body[1], s * v_body[0] + c * v_body[1]))
        length = min(len(v) for v in series.values())
        arr = np.array([np.array(series[t][:length]) for t in odom_topics])          # [N, T, 5]
        return {"t_ns": arr[0, :, 0].astype(np.int64), "ids": np.array([int(ODOM.match(t).group(1)) for t in odom_topics]),
                "pos": arr[:, :, 1:3].transpose(1, 0, 2), "vel": arr[:, :, 3:5].transpose(1, 0, 2), "adj": None}
    finally:
        reader.close()


def resample_indices(t_ns: np.ndarray, dt_s: float) -> np.ndarray:
    """Indices of the samples closest to a grid of step dt_s from the first stamp."""
    grid = np.arange(t_ns[0], t_ns[-1] + 1, dt_s * 1e9)
    return np.unique(np.clip(np.searchsorted(t_ns, grid), 0, len(t_ns) - 1))


def infer_graphs(model, ck: dict, traj: dict, bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(resampled indices [T'], edge probabilities [T', N, N])."""
    dt_s = ck.get("meta", {}).get("dt_s")
    if not dt_s:
        raise InputError(ck["path"], "meta.dt_s", "checkpoint does not record its training time step")
    idx = resample_indices(traj["t_ns"], dt_s)
    if len(idx) < MIN_STEPS:
        raise InputError(bag, "duration", f"{len(idx)} steps of {dt_s:.3f} s; the model needs at least {MIN_STEPS}")
    n = traj["pos"].shape[1]
    max_agents = ck.get("meta", {}).get("max_agents")
    if max_agents is not None and n > max_agents:
        raise InputError(bag, "robots", f"{n} robots, more than the checkpoint was trained for ({max_agents})")
    x = np.concatenate([traj["pos"][idx], traj["vel"][idx]], -1)[None].astype(np.float32)
    if not np.isfinite(x).all():
        raise InputError(bag, "poses", "NaN or inf in the trajectories")
    prob = model.edge_probability(torch.from_numpy(x), torch.ones(1, n, dtype=torch.bool))[0].numpy()
    return idx, prob


def infer_bag(ckpt: Path, bag: Path, out: Path, overwrite: bool = False, threshold: float = 0.5) -> tuple[Path, int]:
    from .graph_training import model_from_checkpoint
    model, ck = model_from_checkpoint(ckpt)
    traj = bag_trajectories(bag)
    idx, prob = infer_graphs(model, ck, traj, bag)
    with BagWriter(out, overwrite=overwrite) as writer:
        for k, i in enumerate(idx):
            stamp = int(traj["t_ns"][i])
            writer.write_msg(INFERRED_GRAPH, stamp, graph_msg(stamp, traj["ids"], prob[k], prob[k] > threshold))
    return out, len(idx)
