"""The cloned control policy: an MLP from the selected neighbours' states to the action.

Input (4 x N_max): for each of up to N_max interacting neighbours, its relative
position (x, y, m) and its velocity (x, y, m/s), both in the robot's body frame,
nearest first.  The neighbour's own velocity, not velocity relative to the robot: the
relative velocity contains the robot's own last command, and a policy cloned from it
learns to repeat its own previous action (the "copycat" failure of behavioural
cloning: in closed loop it then never corrects itself; measured on two_groups: trajectory
error 0.5-0.9 m and constant collisions, against 0.04 m without that leak).  On the robot
the neighbour's velocity is the PLKF's relative velocity plus the robot's odometry.  When fewer neighbours interact, the remaining slots repeat the last
(farthest) interacting neighbour's state, as the paper does; when more do, the N_max
nearest are kept.  With no interacting neighbour the policy is not used: the robot
does what the expert does alone, which for a follower of the flocking law with an
empty neighbour set (and no destination) is to stand still: [0, 0, 0].
Output: the action [vx, vy, omega] (m/s, m/s, rad/s) in the body frame.

Two hidden layers of 512 (ReLU).  Input and output scales are part of the model.
Training uses torch; the controller runs the same weights in numpy (`PolicyWeights`),
so a robot's node needs no torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cbc_sim.errors import InputError

from .selector import PairSelector

FEATURES_PER_NEIGHBOR = 4
ACTION_DIM = 3
POLICY_FORMAT = "cbc-policy"


def neighbor_features(rel_pos: np.ndarray, rel_vel: np.ndarray, n_max: int) -> np.ndarray | None:
    """Features [4 * n_max] from interacting neighbours' rel_pos [K, 2], rel_vel [K, 2] (body frame).

    Returns None when K = 0 (no interacting neighbour).
    """
    rel_pos = np.asarray(rel_pos, float).reshape(-1, 2)
    rel_vel = np.asarray(rel_vel, float).reshape(-1, 2)
    if len(rel_pos) == 0:
        return None
    order = np.argsort(np.linalg.norm(rel_pos, axis=1), kind="stable")[:n_max]
    states = np.concatenate([rel_pos[order], rel_vel[order]], axis=1)            # [k, 4]
    if len(states) < n_max:
        states = np.concatenate([states, np.repeat(states[-1:], n_max - len(states), axis=0)])
    return states.reshape(-1)


NEIGHBOR_RULES = ("all", "range", "knn")


def rule_selection(rel_pos: np.ndarray, rule: str, range_m: float = 1.6, k: int = 2) -> np.ndarray:
    """[K] bool: which of K estimated neighbours (body-frame positions rel_pos [K, 2], m) a
    hand-made rule keeps: all; range (|p| <= range_m); knn (the k nearest).  The simulator's
    graph rules (cbc_sim.graphs), applied to one robot's own estimates with itself at the
    origin, so that a robot selects online exactly as the offline selection did."""
    from cbc_sim.graphs import knn_graph, range_graph
    if rule not in NEIGHBOR_RULES:
        raise ValueError(f"unknown neighbour rule {rule!r} ({' | '.join(NEIGHBOR_RULES)})")
    rel_pos = np.asarray(rel_pos, float).reshape(-1, 2)
    if rule == "all" or len(rel_pos) == 0:
        return np.ones(len(rel_pos), bool)
    pos = np.concatenate([np.zeros((1, 2)), rel_pos])[None]
    mask = np.ones((1, pos.shape[1]), bool)
    if rule == "range":
        return range_graph(pos, mask, range_m)[0, 0, 1:]
    return knn_graph(pos, mask, k)[0, 0, 1:]


@dataclass
class SelectionRule:
    """What a controller acts on of its tracked neighbours: the estimates updated within
    timeout_s, then the hand-made rule (rule_selection), then the policy's n_max nearest
    (neighbor_features' order).  controller_node selects with it online, and the perception
    evaluation replays it on the recorded estimates."""
    rule: str = "all"
    range_m: float = 1.6
    k_nearest: int = 2
    n_max: int = 4
    timeout_s: float = 0.5

    def kept(self, rel_pos: np.ndarray, age_s: np.ndarray) -> np.ndarray:
        """Indices, nearest first, into K estimates rel_pos [K, 2] (body frame, m) of age_s [K]
        (s since their last measurement) that the policy acts on."""
        rel_pos = np.asarray(rel_pos, float).reshape(-1, 2)
        usable = np.nonzero(np.asarray(age_s, float) <= self.timeout_s)[0]
        keep = usable[rule_selection(rel_pos[usable], self.rule, self.range_m, self.k_nearest)]
        order = np.argsort(np.linalg.norm(rel_pos[keep], axis=1), kind="stable")
        return keep[order[:self.n_max]]


def batch_features(rel_pos: np.ndarray, rel_vel: np.ndarray, selected: np.ndarray, n_max: int):
    """Vectorised neighbor_features for many samples.

    rel_pos, rel_vel [M, N, 2] (relative to each sample's robot, body frame), selected [M, N]
    bool.  Returns (features [M', 4 n_max], index [M'] of the samples with >= 1 neighbour).
    """
    dist = np.where(selected, np.linalg.norm(rel_pos, axis=-1), np.inf)
    has = selected.any(1)
    order = np.argsort(dist, axis=1, kind="stable")[:, :n_max]                   # nearest first
    count = np.minimum(selected.sum(1), n_max)
    # Slots beyond the count repeat the last interacting neighbour.
    slot = np.minimum(np.arange(n_max)[None, :], np.maximum(count[:, None] - 1, 0))
    idx = np.take_along_axis(order, slot, axis=1)
    pos = np.take_along_axis(rel_pos, idx[..., None], axis=1)
    vel = np.take_along_axis(rel_vel, idx[..., None], axis=1)
    feats = np.concatenate([pos, vel], axis=-1).reshape(len(rel_pos), -1)
    return feats[has].astype(np.float32), np.nonzero(has)[0]


@dataclass
class PolicyConfig:
    n_max: int = 4
    hidden: int = 512
    lr: float = 1e-3
    batch_size: int = 256
    epochs: int = 30
    weight_decay: float = 0.0
    seed: int = 0
    # Training inputs get Gaussian noise of the size of the online estimates' errors (the
    # PLKF on the cpu detector: about 0.05 m median position error, 0.05-0.2 m/s velocity),
    # so that the policy does not lean on precision it will not have on the robot.
    position_noise_std_m: float = 0.05
    velocity_noise_std_mps: float = 0.1

    def to_dict(self) -> dict:
        return asdict(self)


def build_torch_policy(config: PolicyConfig):
    import torch.nn as nn

    class PolicyMLP(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            d = FEATURES_PER_NEIGHBOR * config.n_max
            self.net = nn.Sequential(nn.Linear(d, config.hidden), nn.ReLU(), nn.Linear(config.hidden, config.hidden),
                                     nn.ReLU(), nn.Linear(config.hidden, ACTION_DIM))
            import torch
            self.register_buffer("in_scale", torch.ones(d))
            self.register_buffer("out_scale", torch.ones(ACTION_DIM))

        def forward(self, x):
            return self.net(x / self.in_scale) * self.out_scale

    return PolicyMLP()


class PolicyWeights:
    """numpy forward pass of a trained policy (what controller_node runs)."""

    def __init__(self, arrays: dict, meta: dict) -> None:
        self.layers = [(arrays[f"w{k}"], arrays[f"b{k}"]) for k in range(3)]
        self.in_scale, self.out_scale = arrays["in_scale"], arrays["out_scale"]
        self.meta = meta
        self.n_max = int(meta["n_max"])
        # who to interact with on true states, learned with the policy (gvae policies; else None)
        self.selector = PairSelector.from_arrays(arrays)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        h = np.asarray(features, np.float32) / self.in_scale
        for k, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if k < 2:
                h = np.maximum(h, 0.0)
        return h * self.out_scale

    def act(self, rel_pos: np.ndarray, rel_vel: np.ndarray) -> np.ndarray:
        """Action for one robot; zero (the expert alone) without interacting neighbours."""
        f = neighbor_features(rel_pos, rel_vel, self.n_max)
        if f is None:
            return np.zeros(ACTION_DIM)
        return self(f[None])[0].astype(float)


def act_on_estimates(policy: "PolicyWeights", selection: SelectionRule, rel_pos: np.ndarray, rel_vel: np.ndarray,
                     age_s: np.ndarray, own_velocity_mps: np.ndarray, max_speed_mps: float,
                     max_omega_radps: float) -> np.ndarray:
    """controller_node's command [vx, vy, omega] (body frame, clamped) from K neighbour estimates:
    rel_pos, rel_vel [K, 2] (relative, body frame, m and m/s), age_s [K] (s since each was
    measured, the message's own age included) and the robot's own velocity (odometry, [2] m/s),
    which turns the relative velocities into the neighbours' own, as the policy learned them.
    A policy output that is not finite gives zero, never NaN."""
    from cbc_sim.kinematics import clip_command
    rel_pos = np.asarray(rel_pos, float).reshape(-1, 2)
    vel = np.asarray(rel_vel, float).reshape(-1, 2) + np.asarray(own_velocity_mps, float)
    keep = selection.kept(rel_pos, age_s)
    action = policy.act(rel_pos[keep], vel[keep])
    if not np.isfinite(action).all():
        action = np.zeros(ACTION_DIM)
    return clip_command(action, max_speed_mps, max_omega_radps)


def export_policy(model, config: PolicyConfig, path: Path, meta: dict, extra_arrays: dict | None = None) -> Path:
    """Write the weights, any extra arrays (the oracle-mode selector's) and the meta data as one
    .npz (no pickles)."""
    import json
    sd = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
    arrays = {"in_scale": sd["in_scale"], "out_scale": sd["out_scale"]}
    for k, layer in enumerate((0, 2, 4)):
        arrays[f"w{k}"], arrays[f"b{k}"] = sd[f"net.{layer}.weight"], sd[f"net.{layer}.bias"]
    arrays.update(extra_arrays or {})
    arrays["meta"] = np.array(json.dumps({"format": POLICY_FORMAT, **config.to_dict(), **meta}, sort_keys=True))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return path


def load_policy(path: Path | str) -> PolicyWeights:
    import json
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "policy file not found (make one with `cbc policy train`)")
    try:
        npz = np.load(path, allow_pickle=False)
        meta = json.loads(str(npz["meta"]))
        arrays = {k: npz[k].astype(np.float32) for k in npz.files if k != "meta"}
    except Exception as exc:
        raise InputError(path, None, f"not a readable policy file ({exc})") from None
    if meta.get("format") != POLICY_FORMAT:
        raise InputError(path, "meta.format", f"not a CBC policy (expected {POLICY_FORMAT!r})")
    for key in ("w0", "b0", "w1", "b1", "w2", "b2", "in_scale", "out_scale"):
        if key not in arrays:
            raise InputError(path, key, "missing from the policy file")
    d = FEATURES_PER_NEIGHBOR * int(meta.get("n_max", 0))
    if arrays["w0"].shape[1] != d or arrays["w2"].shape[0] != ACTION_DIM:
        raise InputError(path, "w0", f"input size {arrays['w0'].shape[1]} does not fit N_max={meta.get('n_max')} "
                         f"(expected {d})")
    return PolicyWeights(arrays, meta)
