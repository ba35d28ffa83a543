"""One training loop for every learned graph-inference model (GVAE, NRI, dNRI, GAT, IMMA, GST),
their checkpoints, and edge prediction over a dataset split.

A model provides `normalizer` (fitted here on the training split), `loss(x, mask)` ->
(loss, stats) and `edge_probability(x, mask)` -> [B, T, N, N].  The same code runs on
CPU and GPU; under `torchrun` (WORLD_SIZE > 1) it trains with DistributedDataParallel:
every epoch one shuffle of the training simulations, the same on every rank, is dealt out
in equal shares (`rank_share`), rank 0 validates and writes the checkpoints.

Model selection is unsupervised: the checkpoint kept as `best.pt` is the one with the
lowest validation loss (ELBO for the VAEs); validation F1 is only displayed.
"""

from __future__ import annotations

import gc
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cbc_sim.dataset import Trajectories
from cbc_sim.errors import InputError

from .edge_metric import EdgeCounts, count_edges

CHECKPOINT_FORMAT = "cbc-graph-model"
CHECKPOINT_VERSION = 1


def trajectories_tensors(traj: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
    """(x [S, T, N, 4] float32, mask [S, N] bool); absent agents are zeroed."""
    x = np.concatenate([traj.pos, traj.vel], -1)
    x = np.where(traj.mask[:, None, :, None], x, 0.0).astype(np.float32)
    return torch.from_numpy(x), torch.from_numpy(traj.mask.astype(bool))


def data_fingerprint(traj: Trajectories) -> str:
    h = hashlib.sha256()
    for arr in (traj.pos, traj.vel, traj.mask):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


@torch.no_grad()
def predict_edges(model, traj: Trajectories, batch_size: int = 32, device: str = "cpu") -> np.ndarray:
    """Edge probabilities [S, T, N, N] for a whole split (full sequences)."""
    model.eval()
    x, mask = trajectories_tensors(traj)
    out = []
    for s in range(0, len(x), batch_size):
        out.append(model.edge_probability(x[s:s + batch_size].to(device), mask[s:s + batch_size].to(device)).cpu())
    return torch.cat(out).numpy()


def evaluate_split(model, traj: Trajectories, threshold: float = 0.5, device: str = "cpu") -> EdgeCounts:
    prob = predict_edges(model, traj, device=device)
    return count_edges(prob > threshold, traj.adj, traj.mask)


@torch.no_grad()
def mean_loss(model, x: torch.Tensor, mask: torch.Tensor, batch_size: int, device: str, window: int = 0) -> float:
    """Mean loss per simulation, over consecutive windows of the training length when set."""
    model.eval()
    if window and window < x.shape[1]:
        k = x.shape[1] // window
        x = x[:, :k * window].reshape(x.shape[0] * k, window, *x.shape[2:])
        mask = mask.repeat_interleave(k, 0)
    total, n = 0.0, 0
    for s in range(0, len(x), batch_size):
        loss, _ = model.loss(x[s:s + batch_size].to(device), mask[s:s + batch_size].to(device))
        total += float(loss) * len(x[s:s + batch_size])
        n += len(x[s:s + batch_size])
    return total / max(n, 1)


@dataclass
class TrainResult:
    epochs_run: int
    seconds: float
    best_val_loss: float
    history: list


def world_and_rank() -> tuple[int, int]:
    """(number of processes, this one's rank) as torchrun sets them; (1, 0) without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return world, rank


def rank_share(order: np.ndarray, rank: int, world: int) -> np.ndarray:
    """Rank `rank`'s part of one epoch's shuffled simulation indices, every part equally long.

    DistributedDataParallel all-reduces the gradients at every step, so every rank must run the
    same number of batches: with unequal parts a rank with one batch more waits for the others
    (NCCL hangs, gloo fails). The order is wrapped round to a multiple of `world`, as torch's
    DistributedSampler does; with one rank it is returned unchanged.
    """
    per_rank = -(-len(order) // world)
    return np.resize(order, per_rank * world)[rank::world]


def train(model, config, train_traj: Trajectories, val_traj: Trajectories, out_dir: Path,
          device: str = "cpu", resume: bool = False, progress: bool = True, meta: dict | None = None,
          time_limit_s: float | None = None) -> TrainResult:
    """Train `model` with Adam; write out_dir/{last,best}.pt and history.json."""
    world, rank = world_and_rank()
    distributed = world > 1
    started_group = distributed and not torch.distributed.is_initialized()
    if started_group:
        torch.distributed.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        if device.startswith("cuda"):
            device = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
            torch.cuda.set_device(device)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed + rank)          # the Gumbel noise: a stream per rank
    # Shuffles and windows: one stream, the same on every rank (every rank draws alike, so the
    # streams stay together), so that the ranks' shares of an epoch never overlap.
    rng = np.random.default_rng(config.seed)
    x_train, m_train = trajectories_tensors(train_traj)
    x_val, m_val = trajectories_tensors(val_traj)
    model.normalizer.fit(x_train, m_train)
    if hasattr(model, "fit_decoder") and not resume:        # a decoder fitted before training
        try:
            model.fit_decoder(x_train, m_train)
        except ValueError as exc:
            raise InputError(getattr(train_traj, "path", "training split"), "vel",
                             f"cannot fit the decoder: {exc}") from None
    model.to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    start_epoch, history, best = 0, [], math.inf
    last = out_dir / "last.pt"
    if resume:
        if not last.exists():
            raise InputError(last, None, "no checkpoint to resume from")
        ck = load_checkpoint(last, map_location=device)
        model.load_state_dict(ck["state_dict"])
        optimizer.load_state_dict(ck["optimizer"])
        start_epoch, history = ck["epoch"], ck.get("history", [])
        best = min([h["val_loss"] for h in history], default=math.inf)
    net = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    t0 = time.monotonic()
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=config.epochs, initial=start_epoch, desc=f"{model.name} epochs", dynamic_ncols=True)
    epoch = start_epoch
    for epoch in range(start_epoch, config.epochs):
        model.train()
        model.warmup = epoch < getattr(config, "prior_warmup_epochs", 0)
        model.progress = epoch / max(1, config.epochs - 1)     # for a temperature schedule
        order = rank_share(rng.permutation(np.arange(len(x_train))), rank, world)
        losses = []
        for s in range(0, len(order), config.batch_size):
            idx = order[s:s + config.batch_size]
            xb, mb = x_train[idx], m_train[idx]
            if config.window and config.window < xb.shape[1]:
                t0w = int(rng.integers(0, xb.shape[1] - config.window + 1))
                xb = xb[:, t0w:t0w + config.window]
            # forward() is loss(): DistributedDataParallel syncs gradients through it.
            loss, _ = net(xb.to(device), mb.to(device))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            losses.append(float(loss.detach()))
        train_loss = float(np.mean(losses))
        if distributed:                                 # the mean over every rank's batches
            total = torch.tensor([train_loss], device=device)
            torch.distributed.all_reduce(total)
            train_loss = float(total) / world
        if rank == 0:
            val_loss = mean_loss(model, x_val, m_val, config.batch_size, device, config.window)
            counts = evaluate_split(model, val_traj, device=device) if val_traj.adj is not None else EdgeCounts()
            rec = {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
                   "val_f1": counts.f1, "val_precision": counts.precision, "val_recall": counts.recall,
                   "seconds": time.monotonic() - t0}
            history.append(rec)
            save_checkpoint(last, model, config, optimizer, epoch + 1, history, meta)
            if val_loss < best:
                best = val_loss
                save_checkpoint(out_dir / "best.pt", model, config, None, epoch + 1, history, meta)
            (out_dir / "history.json").write_text(json.dumps(history, indent=1))
            if bar is not None:
                bar.set_postfix(loss=f"{rec['train_loss']:.3g}", val_loss=f"{val_loss:.3g}", val_f1=f"{counts.f1:.3f}")
                bar.update(1)
        stop = time_limit_s is not None and time.monotonic() - t0 > time_limit_s
        if distributed:                                 # rank 0's clock decides for every rank
            flag = torch.tensor([float(stop)], device=device)
            torch.distributed.broadcast(flag, 0)
            stop = bool(flag)
        if stop:
            break
    if bar is not None:
        bar.close()
    if started_group:
        # DistributedDataParallel holds the process group: both go here, once every rank is
        # done, not at interpreter exit, where a rank then died in std::terminate ("terminate
        # called without an active exception", SIGABRT) after its training: 7 of 36 two-process
        # CPU runs before, 0 of 48 after (2026-12-24)
        del net
        gc.collect()
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
    return TrainResult(epoch + 1 - start_epoch, time.monotonic() - t0, best, history)


def save_checkpoint(path: Path, model, config, optimizer, epoch: int, history: list, meta: dict | None) -> None:
    payload = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "method": model.name,
        "config": config.to_dict(), "state_dict": model.state_dict(), "epoch": epoch, "history": history,
        "meta": meta or {},
    }
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    tmp = Path(path).with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, map_location: str = "cpu") -> dict:
    """Read a checkpoint; refuse anything that is not one of ours with a message."""
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt"
    if not path.is_file():
        raise InputError(path, None, "checkpoint not found (train one with `cbc gvae train`)")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise InputError(path, None, f"not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise InputError(path, "format", f"not a CBC graph-model checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    if ck.get("version") != CHECKPOINT_VERSION:
        raise InputError(path, "version", f"checkpoint version {ck.get('version')} is not supported "
                         f"(expected {CHECKPOINT_VERSION})")
    for key in ("method", "config", "state_dict"):
        if key not in ck:
            raise InputError(path, key, "missing from the checkpoint")
    ck["path"] = path
    return ck


def build_model(method: str, config: dict | None = None, preset: str = "cpu"):
    """A graph model by name ('gvae' or a name of `baselines.LEARNED`) from a config dict or a preset."""
    from .baselines import LEARNED, BaselineConfig
    from .gvae import GVAE, GVAEConfig
    if method == "gvae":
        cfg = GVAEConfig(**config) if config else GVAEConfig.preset(preset)
        return GVAE(cfg)
    if method in LEARNED:
        cfg = BaselineConfig(**config) if config else BaselineConfig()
        return LEARNED[method](cfg)
    raise InputError("checkpoint", "method", f"unknown graph model {method!r} ({', '.join(['gvae', *LEARNED])})")


def model_from_checkpoint(path: Path, map_location: str = "cpu"):
    """(model, checkpoint dict) with weights loaded; a mismatched checkpoint is refused."""
    ck = load_checkpoint(path, map_location)
    try:
        model = build_model(ck["method"], ck["config"])
        model.load_state_dict(ck["state_dict"])
    except (TypeError, RuntimeError, ValueError) as exc:
        raise InputError(ck["path"], "state_dict", f"does not match a {ck['method']} model "
                         f"({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, ck
