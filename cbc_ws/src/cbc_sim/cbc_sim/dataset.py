"""Expert trajectory datasets: generation, deterministic .npz files, validated loading.

Format (one file per split, DIR/train.npz, DIR/val.npz, DIR/test.npz, 80/10/10):

  pos     float32 [S, T, N, 2]  m, world frame
  vel     float32 [S, T, N, 2]  m/s, world frame, the velocity commanded at step t
  adj     uint8   [S, T, N, N]  adj[s,t,i,j] = 1 when agent i uses agent j at step t
                                (diagonal 0); may be [S, N, N] when the graph never changes
  mask    bool    [S, N]        agent present (padding mixes 3..9 agents); optional
  dt      float64 []            s between stored steps
  yaw     float32 [S, T, N]     rad, world frame (extra: for behavioural cloning)
  action  float32 [S, T, N, 3]  expert command [vx, vy, omega] in the body frame (extra)
  role    int8    [S, N]        0 follower, 1 leader, 2 random walker (extra)
  group   int8    [S, N]        scenario group, 0 none (extra)
  rule    int8    [S]           graph rule per simulation, index into meta.rule_names
  meta    str     []            JSON: every parameter, seed, command, rule names

Same parameters and seed give the same bytes, whatever the number of workers:
simulations are made in fixed chunks, each seeded from (seed, chunk index), and
the zip members carry a fixed timestamp.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError
from .params import SimParams
from .push import FollowerPush, check_push
from .scenarios import RULE_NAMES, make_swarm

SPLITS = (("train", 0.8), ("val", 0.1), ("test", 0.1))
CHUNK_SIMS = 250
FORMAT_VERSION = 1


@dataclass
class DatasetSpec:
    sims: int
    steps: int
    stride: int = 5          # simulator steps per stored step (dt = stride * params.dt_s)
    seed: int = 0
    # Followers pushed off their commanded motion by a random velocity disturbance (std m/s,
    # Ornstein-Uhlenbeck with correlation time push_time_s), as in DART (Laskey et al. 2017):
    # the expert then shows how it recovers from states it would never reach by itself (a
    # neighbour at 0.4 m: <1% of undisturbed two_groups steps), which a clone must know.  The
    # push moves the positions only: `vel` and `action` stay what the expert commanded, so
    # the flocking law holds exactly on every stored step.  0 = off (the files are then
    # byte-identical to those of a dataset without the option).
    push_std_mps: float = 0.0
    push_time_s: float = 1.0

    def validate(self) -> None:
        check_push(self.push_std_mps, self.push_time_s)
        if self.sims < 10:
            raise ConfigError("sims", self.sims, "at least 10 simulations (80/10/10 split)")
        if self.steps < 2:
            raise ConfigError("steps", self.steps, "at least 2 stored steps")
        if self.stride < 1:
            raise ConfigError("stride", self.stride, "an integer >= 1")


def simulate_chunk(params: SimParams, spec: DatasetSpec, chunk: int, n_sims: int) -> dict:
    """Run `n_sims` expert simulations (global indices from chunk * CHUNK_SIMS)."""
    rng = np.random.default_rng([spec.seed, chunk])
    swarm = make_swarm(params, n_sims, rng, first_sim_index=chunk * CHUNK_SIMS)
    b, n, t_total = n_sims, swarm.n_agents, spec.steps
    out = {
        "pos": np.zeros((b, t_total, n, 2), np.float32),
        "vel": np.zeros((b, t_total, n, 2), np.float32),
        "yaw": np.zeros((b, t_total, n), np.float32),
        "action": np.zeros((b, t_total, n, 3), np.float32),
        "adj": np.zeros((b, t_total, n, n), np.uint8),
    }
    push = (FollowerPush(swarm, spec.push_std_mps, spec.push_time_s, [spec.seed, chunk, 1])
            if spec.push_std_mps > 0 else None)
    for t in range(t_total):
        for k in range(spec.stride):
            cmd, adj = swarm.expert_command()
            if k == 0:
                out["pos"][:, t] = swarm.pos
                out["yaw"][:, t] = swarm.yaw
                out["action"][:, t] = cmd
                out["adj"][:, t] = adj
            swarm.step(cmd)
            if k == 0:
                out["vel"][:, t] = swarm.vel
            if push is not None:
                push.apply(swarm, params.dt_s)
    out["mask"] = swarm.mask.copy()
    out["role"] = swarm.role.copy()
    out["group"] = swarm.group.copy()
    out["rule"] = swarm.rule.copy()
    return out


def _simulate_chunk_args(args):
    return simulate_chunk(*args)


def generate(params: SimParams, spec: DatasetSpec, workers: int = 1, progress: bool = True) -> dict:
    """All simulations of a dataset, concatenated: dict of arrays [S, ...]."""
    params.validate()
    spec.validate()
    chunks = [(params, spec, c, min(CHUNK_SIMS, spec.sims - c * CHUNK_SIMS))
              for c in range((spec.sims + CHUNK_SIMS - 1) // CHUNK_SIMS)]
    results = []
    bar = _progress(total=spec.sims, desc="simulations", unit="sim", enabled=progress)
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for res in pool.map(_simulate_chunk_args, chunks):
                results.append(res)
                bar.update(len(res["rule"]))
    else:
        for c in chunks:
            results.append(simulate_chunk(*c))
            bar.update(c[3])
    bar.close()
    return {k: np.concatenate([r[k] for r in results]) for k in results[0]}


def _progress(total: int, desc: str, unit: str, enabled: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True)


def split_indices(n: int) -> dict:
    """Contiguous 80/10/10 split (simulations are i.i.d.; rules cycle every 3 sims)."""
    n_train = int(round(n * SPLITS[0][1]))
    n_val = int(round(n * SPLITS[1][1]))
    return {"train": np.arange(0, n_train), "val": np.arange(n_train, n_train + n_val),
            "test": np.arange(n_train + n_val, n)}


def write_npz(path: Path, arrays: dict) -> None:
    """Deterministic .npz (fixed member timestamps), written to a temporary name first."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def prepare_output_dir(out: Path, overwrite: bool) -> Path:
    """Refuse an existing output unless overwrite; return a fresh temporary sibling to fill."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise ConfigError("--out", str(out), "a path that does not exist yet (or pass --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + f".partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return tmp


def commit_output_dir(tmp: Path, out: Path) -> None:
    """Move a completed temporary output to its final name (replacing an old one)."""
    out = Path(out)
    if out.exists():
        old = out.with_name(out.name + f".old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def write_dataset(out: Path, params: SimParams, spec: DatasetSpec, workers: int = 1,
                  overwrite: bool = False, progress: bool = True, command: str = "") -> dict:
    """Generate and write DIR/{train,val,test}.npz. Returns {split: n_sims}."""
    params.validate()
    spec.validate()
    tmp = prepare_output_dir(out, overwrite)
    try:
        data = generate(params, spec, workers, progress)
        meta = {"format_version": FORMAT_VERSION, "params": params.to_dict(),
                "sims": spec.sims, "steps": spec.steps, "stride": spec.stride, "seed": spec.seed,
                "dt_s": params.dt_s * spec.stride, "rule_names": list(RULE_NAMES), "command": command}
        if spec.push_std_mps > 0:
            meta.update(push_std_mps=spec.push_std_mps, push_time_s=spec.push_time_s)
        sizes = {}
        for split, idx in split_indices(spec.sims).items():
            arrays = {k: v[idx] for k, v in data.items()}
            arrays["dt"] = np.float64(params.dt_s * spec.stride)
            arrays["meta"] = np.array(json.dumps({**meta, "split": split}, sort_keys=True))
            write_npz(tmp / f"{split}.npz", arrays)
            sizes[split] = len(idx)
        commit_output_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sizes


# --- loading ------------------------------------------------------------------------------------

@dataclass
class Trajectories:
    """One validated split. `adj` is always expanded to [S, T, N, N]."""

    path: Path
    pos: np.ndarray
    vel: np.ndarray
    adj: np.ndarray | None
    mask: np.ndarray
    dt: float
    extra: dict
    meta: dict

    @property
    def n_sims(self) -> int:
        return self.pos.shape[0]

    @property
    def n_steps(self) -> int:
        return self.pos.shape[1]

    @property
    def n_agents(self) -> int:
        return self.pos.shape[2]


def load_split(path: Path, require_adj: bool = True, min_steps: int = 2) -> Trajectories:
    """Load and check one split file; every problem names the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    try:
        npz = np.load(path, allow_pickle=False)
        files = set(npz.files)
    except Exception as exc:
        raise InputError(path, None, f"not a readable .npz file ({exc})") from None
    need = ["pos", "vel"] + (["adj"] if require_adj else [])
    for name in need:
        if name not in files:
            raise InputError(path, name, f"missing array (the file has: {', '.join(sorted(files)) or 'none'})")

    def get(name):
        try:
            return npz[name]
        except Exception as exc:
            raise InputError(path, name, f"unreadable array ({exc})") from None

    pos, vel = get("pos"), get("vel")
    if pos.ndim != 4 or pos.shape[-1] != 2:
        raise InputError(path, "pos", f"expected shape [S, T, N, 2], got {list(pos.shape)}")
    s, t, n, _ = pos.shape
    if t < min_steps:
        raise InputError(path, "pos", f"expected at least {min_steps} steps, got T={t}")
    if vel.shape != pos.shape:
        raise InputError(path, "vel", f"expected shape {list(pos.shape)} like pos, got {list(vel.shape)}")
    for name, arr in (("pos", pos), ("vel", vel)):
        if not np.issubdtype(arr.dtype, np.floating):
            raise InputError(path, name, f"expected a float array, got {arr.dtype}")
    mask = get("mask").astype(bool) if "mask" in files else np.ones((s, n), bool)
    if mask.shape != (s, n):
        raise InputError(path, "mask", f"expected shape [S, N] = {[s, n]}, got {list(mask.shape)}")
    for name, arr in (("pos", pos), ("vel", vel)):
        bad = ~np.isfinite(arr) & mask[:, None, :, None]
        if bad.any():
            where = np.argwhere(bad)[0]
            raise InputError(path, name, f"NaN or inf at [s={where[0]}, t={where[1]}, agent={where[2]}]")
    adj = None
    if "adj" in files:
        adj = get("adj")
        if adj.shape == (s, n, n):
            adj = np.broadcast_to(adj[:, None], (s, t, n, n))
        if adj.shape != (s, t, n, n):
            raise InputError(path, "adj", f"expected shape [S, T, N, N] = {[s, t, n, n]} or [S, N, N], "
                             f"got {list(adj.shape)}")
        if adj.size and adj.max() > 1:
            raise InputError(path, "adj", "expected 0/1 entries")
    dt = float(get("dt")) if "dt" in files else 1.0
    if not (dt > 0 and np.isfinite(dt)):
        raise InputError(path, "dt", f"expected a positive time step in s, got {dt}")
    meta = {}
    if "meta" in files:
        try:
            meta = json.loads(str(get("meta")))
        except ValueError:
            raise InputError(path, "meta", "not valid JSON") from None
    extra = {k: get(k) for k in ("yaw", "action", "role", "group", "rule") if k in files}
    if "action" in extra and extra["action"].shape != (s, t, n, 3):
        raise InputError(path, "action", f"expected shape [S, T, N, 3] = {[s, t, n, 3]}, got "
                         f"{list(extra['action'].shape)}")
    if "yaw" in extra and extra["yaw"].shape != (s, t, n):
        raise InputError(path, "yaw", f"expected shape [S, T, N] = {[s, t, n]}, got {list(extra['yaw'].shape)}")
    return Trajectories(path, pos.astype(np.float32), vel.astype(np.float32),
                        None if adj is None else adj.astype(np.uint8), mask, dt, extra, meta)


def load_dataset(directory: Path, splits=("train", "val", "test"), **kw) -> dict:
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(directory, None, "dataset directory not found (make one with `cbc sim dataset`)")
    return {s: load_split(directory / f"{s}.npz", **kw) for s in splits}
