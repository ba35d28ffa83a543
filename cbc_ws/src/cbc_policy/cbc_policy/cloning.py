"""Behavioural cloning: (neighbour states -> expert action) samples and the training loop.

Samples come from a dataset directory (cbc sim dataset: pos, vel, yaw, action, adj,
role, mask) or from a recorded bag (/swarm/ground_truth and /robot_<i>/expert_cmd).
The neighbour set of each sample comes from the chosen selection:
  truth   the expert's own interaction graph (adj)
  range   within 1.6 m;  knn: the 2 nearest;  vision: seen within 3 m, not occluded
  gvae    the graph a trained GVAE infers from the trajectories ("ours"); the policy file
          also carries a selector fitted to that graph from positions alone (fit_selector,
          cbc_policy.selector), what oracle-mode evaluation selects with
The expert's actions were produced with the true graph, so any other selection
clones the expert from the wrong neighbours: that gap is what the evaluation measures.

Neighbour velocities are the ones observable at step t: the velocity each robot
applied over the previous step (zero at t = 0); positions relative to the robot and
neighbour velocities are expressed in the robot's body frame (see policy.py).  Only followers are cloned (leaders and walkers are scripted).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cbc_sim.errors import ConfigError, InputError
from cbc_sim.graphs import knn_graph, range_graph, vision_graph
from cbc_sim.kinematics import rotate
from cbc_sim.params import FOLLOWER, SimParams

from .policy import PolicyConfig, batch_features, build_torch_policy, export_policy
from .selector import PairSelector, fit_pair_selector

SELECTIONS = ("gvae", "range", "knn", "vision", "truth")


@dataclass
class Episodes:
    """Trajectories [S, T, N, ...] of one or more runs, with what cloning needs."""

    pos: np.ndarray        # [S, T, N, 2] m
    yaw: np.ndarray        # [S, T, N] rad
    vel: np.ndarray        # [S, T, N, 2] velocity applied from t to t+1, m/s
    action: np.ndarray     # [S, T, N, 3] expert body-frame command
    adj: np.ndarray        # [S, T, N, N] true graph
    follower: np.ndarray   # [S, N] bool
    mask: np.ndarray       # [S, N] bool
    dt: float
    source: str


def load_episodes(path: Path) -> Episodes:
    """From a dataset directory (train split unless a .npz file is named) or a bag."""
    path = Path(path)
    if path.is_dir() and (path / "metadata.yaml").exists():
        return _episodes_from_bag(path)
    from cbc_sim.dataset import load_split
    file = path / "train.npz" if path.is_dir() else path
    traj = load_split(file)
    for field in ("yaw", "action", "role"):
        if field not in traj.extra:
            raise InputError(file, field, "missing array: behavioural cloning needs yaw, action and role")
    return Episodes(traj.pos, traj.extra["yaw"], traj.vel, traj.extra["action"], traj.adj,
                    (traj.extra["role"] == FOLLOWER) & traj.mask, traj.mask, traj.dt, str(file))


def _episodes_from_bag(bag: Path) -> Episodes:
    from cbc_sim.bag import open_bag, read_messages, require_topics
    from cbc_sim.ros_convert import stamp_to_ns, swarm_state_arrays, twist_array
    reader = open_bag(bag)
    try:
        require_topics(reader, bag, {"/swarm/ground_truth": "poses and the true graph"})
        states = {}
        for _, _, msg in read_messages(reader, ["/swarm/ground_truth"]):
            states[stamp_to_ns(msg.header.stamp)] = swarm_state_arrays(msg)
        ids = next(iter(states.values()))["ids"]
        cmd_topics = [f"/robot_{i}/expert_cmd" for i in ids]
        require_topics(reader, bag, {t: "the expert's commands" for t in cmd_topics})
        cmds = {}
        for topic, t, msg in read_messages(reader, cmd_topics):
            cmds.setdefault(t, {})[int(topic.split("/")[1].split("_")[1])] = twist_array(msg)
    finally:
        reader.close()
    stamps = sorted(t for t in states if t in cmds and len(cmds[t]) == len(ids))
    if len(stamps) < 2:
        raise InputError(bag, "/robot_<i>/expert_cmd", "no steps with ground truth and every robot's expert command")
    pos = np.array([states[t]["pos"] for t in stamps])[None]
    yaw = np.array([states[t]["yaw"] for t in stamps])[None]
    vel = np.array([states[t]["vel"] for t in stamps])[None]
    adj_list = [states[t]["adj"] for t in stamps]
    if any(a is None for a in adj_list):
        raise InputError(bag, "/swarm/ground_truth", "the ground truth carries no interaction graph")
    adj = np.array(adj_list)[None].astype(np.uint8)
    action = np.array([[cmds[t][i] for i in ids] for t in stamps])[None]
    # Followers: robots that take anyone into account in the recorded ground truth.
    follower = adj[0].any(axis=(0, 2))[None]
    dt = float(np.median(np.diff(stamps)) * 1e-9)
    # Ground truth velocities are those applied over the step that led to t: shift them
    # to this module's convention (applied from t to t+1).
    vel = np.concatenate([vel[:, 1:], vel[:, -1:]], axis=1)
    return Episodes(pos, yaw, vel, action, adj, follower, np.ones(follower.shape, bool), dt, str(bag))


def selection_graph(ep: Episodes, selection: str, gvae_ckpt: Path | None = None,
                    sim: SimParams | None = None) -> np.ndarray:
    """[S, T, N, N] bool neighbour sets of every follower under a selection method."""
    sim = sim or SimParams()
    s, t, n, _ = ep.pos.shape
    flat = ep.pos.reshape(s * t, n, 2)
    mask = np.repeat(ep.mask, t, axis=0)
    if selection == "truth":
        g = ep.adj.astype(bool)
    elif selection == "range":
        g = range_graph(flat, mask, sim.graph.radius_m).reshape(s, t, n, n)
    elif selection == "knn":
        g = knn_graph(flat, mask, sim.graph.k_nearest).reshape(s, t, n, n)
    elif selection == "vision":
        g = vision_graph(flat, mask, sim.graph.detection_range_m, sim.robot.diameter_m).reshape(s, t, n, n)
    elif selection == "gvae":
        if gvae_ckpt is None:
            raise ConfigError("--gvae", None, "a GVAE checkpoint (cbc gvae train) for --selection gvae")
        g = gvae_graph(ep, gvae_ckpt)
    else:
        raise ConfigError("--selection", selection, "one of " + ", ".join(SELECTIONS))
    return g & ep.follower[:, None, :, None]


def gvae_graph(ep: Episodes, ckpt: Path, threshold: float = 0.5) -> np.ndarray:
    """The GVAE's graph at its own time step, held between its steps: [S, T, N, N] bool."""
    import torch

    from .graph_training import model_from_checkpoint
    model, ck = model_from_checkpoint(ckpt)
    dt_model = ck.get("meta", {}).get("dt_s") or ep.dt
    stride = max(1, int(round(dt_model / ep.dt)))
    s, t, n, _ = ep.pos.shape
    # The GVAE sees the velocity applied over the step that led to each state.
    vel_prev = np.concatenate([np.zeros_like(ep.vel[:, :1]), ep.vel[:, :-1]], axis=1)
    idx = np.arange(0, t, stride)
    x = np.concatenate([ep.pos[:, idx], vel_prev[:, idx]], -1).astype(np.float32)
    out = np.zeros((s, t, n, n), bool)
    for k in range(s):
        prob = model.edge_probability(torch.from_numpy(x[k:k + 1]), torch.from_numpy(ep.mask[k:k + 1]))[0].numpy()
        out[k] = np.repeat(prob > threshold, stride, axis=0)[:t]
    return out


def held_out_count(n: int, fraction: float = 0.1) -> int:
    """How many of n simulations (or steps) are held out for validation: the last ones."""
    return max(1, int(round(n * fraction))) if n > 1 else 0


@dataclass
class CloningSamples:
    """The (neighbour states -> expert action) samples of every follower step with >= 1 neighbour."""

    features: np.ndarray   # [M, 4 n_max] per slot [x_m, y_m, vx_mps, vy_mps], body frame
    actions: np.ndarray    # [M, 3] expert [vx_mps, vy_mps, omega_radps]
    sim: np.ndarray        # [M] the simulation each sample comes from
    step: np.ndarray       # [M] its step
    robot: np.ndarray      # [M] the follower it is the action of
    n_sims: int
    n_steps: int

    def held_out(self, fraction: float = 0.1) -> tuple[np.ndarray, str]:
        """(bool [M], description): the samples of the last `fraction` of the simulations, or of the
        last `fraction` of the steps when the data is one run (a bag). Samples of one simulation
        are strongly correlated, so a random tenth of the samples would validate on near-copies
        of the training samples."""
        if self.n_sims > 1:
            k = held_out_count(self.n_sims, fraction)
            return self.sim >= self.n_sims - k, f"the last {k} of {self.n_sims} simulations"
        k = held_out_count(self.n_steps, fraction)
        return self.step >= self.n_steps - k, f"the last {k} of {self.n_steps} steps of one run"


def cloning_samples(ep: Episodes, graph: np.ndarray, n_max: int) -> CloningSamples:
    """The samples of every follower step with >= 1 neighbour selected in graph [S, T, N, N]."""
    s, t, n, _ = ep.pos.shape
    vel_obs = np.concatenate([np.zeros_like(ep.vel[:, :1]), ep.vel[:, :-1]], axis=1)   # observable at t
    rel_p = ep.pos[:, :, None, :, :] - ep.pos[:, :, :, None, :]                          # [S, T, i, j, 2]
    rel_v = np.broadcast_to(vel_obs[:, :, None, :, :], rel_p.shape)                      # v_j, world
    yaw = np.broadcast_to(ep.yaw[:, :, :, None], rel_p.shape[:-1])
    rel_p, rel_v = rotate(rel_p, -yaw), rotate(rel_v, -yaw)
    sel = graph & ~np.eye(n, dtype=bool)
    rows = np.broadcast_to(ep.follower[:, None, :], (s, t, n)).reshape(-1)
    feats, idx = batch_features(rel_p.reshape(-1, n, 2)[rows], rel_v.reshape(-1, n, 2)[rows],
                                sel.reshape(-1, n)[rows], n_max)
    actions = ep.action.reshape(-1, 3)[rows][idx].astype(np.float32)
    flat_row = np.flatnonzero(rows)[idx]                    # index into the flattened [S, T, N]
    return CloningSamples(feats, actions, flat_row // (t * n), (flat_row // n) % t, flat_row % n, s, t)


def train_policy(samples: CloningSamples, config: PolicyConfig, out: Path, meta: dict,
                 progress: bool = True, extra_arrays: dict | None = None) -> dict:
    """Train the MLP with MSE on all but the held-out samples (CloningSamples.held_out: the last
    tenth of the simulations), report the action error on those; write the .npz policy (with any
    extra arrays)."""
    import torch
    source = meta.get("data", "data")
    features, actions = samples.features, samples.actions
    if len(features) < 10:
        raise InputError(source, "samples", f"only {len(features)} follower steps with "
                         "neighbours; need at least 10")
    held_out, split = samples.held_out()
    if held_out.all() or not held_out.any():
        raise InputError(source, "samples", f"expected follower steps with neighbours both in {split} (held out "
                         f"for validation) and before them; got {int(held_out.sum())} of {len(features)} held out")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    val, tr = np.flatnonzero(held_out), np.flatnonzero(~held_out)
    x = torch.from_numpy(features)
    y = torch.from_numpy(actions)
    model = build_torch_policy(config)
    model.in_scale.copy_(x[tr].std(0).clamp_min(1e-3))
    model.out_scale.copy_(y[tr].std(0).clamp_min(1e-3))
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = (len(tr) + config.batch_size - 1) // config.batch_size
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs * steps_per_epoch)
    # per-slot features are [x_m, y_m, vx_mps, vy_mps]
    noise_std = torch.tensor([config.position_noise_std_m] * 2 + [config.velocity_noise_std_mps] * 2,
                             dtype=x.dtype).repeat(config.n_max)
    t0 = time.monotonic()
    from tqdm import tqdm
    bar = tqdm(range(config.epochs), desc="policy epochs", disable=not progress, dynamic_ncols=True)
    history = []
    for _ in bar:
        model.train()
        perm = rng.permutation(tr)
        for s in range(0, len(perm), config.batch_size):
            b = perm[s:s + config.batch_size]
            loss = torch.nn.functional.mse_loss(model(x[b] + noise_std * torch.randn_like(x[b])), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        model.eval()
        with torch.no_grad():
            err = (model(x[val]) - y[val]).norm(dim=1).mean().item()
        history.append(err)
        bar.set_postfix(val_action_error=f"{err:.4f}")
    zero_err = float(np.linalg.norm(actions[val], axis=1).mean())
    meta = {**meta, "val_action_error": history[-1], "val_zero_action_error": zero_err, "val_split": split,
            "samples": int(len(features)), "val_samples": int(len(val)), "seconds": time.monotonic() - t0}
    export_policy(model, config, out, meta, extra_arrays)
    return meta


def fit_selector(ep: Episodes, graph: np.ndarray, val_fraction: float = 0.1) -> tuple[PairSelector, dict]:
    """The oracle-mode selector (cbc_policy.selector) for a selection's graph [S, T, N, N]: fitted
    on the first sims, scored (pooled edge P/R/F1 on the followers' rows) on the last
    `val_fraction` of them, then refitted on all."""
    from .edge_metric import count_edges
    s, t, n, _ = ep.pos.shape
    flat = lambda a: a.reshape(-1, *a.shape[2:])
    steps_mask = lambda m: np.repeat(m, t, axis=0)
    rows = np.broadcast_to(ep.follower[:, None, :], (s, t, n))
    n_val = held_out_count(s, val_fraction)
    fit = slice(0, s - n_val)
    sel = fit_pair_selector(flat(ep.pos[fit]), steps_mask(ep.mask[fit]), flat(graph[fit]), flat(rows[fit]))
    figures = {}
    if n_val:
        v = slice(s - n_val, s)
        pred = sel(flat(ep.pos[v]), steps_mask(ep.mask[v])).reshape(graph[v].shape) & rows[v][..., None]
        c = count_edges(pred, graph[v] & rows[v][..., None], ep.mask[v]).as_dict()
        figures = {"selector_val_precision": c["precision"], "selector_val_recall": c["recall"],
                   "selector_val_f1": c["f1"]}
    return fit_pair_selector(flat(ep.pos), steps_mask(ep.mask), flat(graph), flat(rows)), figures
