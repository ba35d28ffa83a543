"""The visual-attention U-Net: where in the panorama the robot should look.

Five levels with (32, 64, 128, 256, 512) filters times a width multiplier and kernel
sizes (3, 3, 3, 5, 5), two convolutions (+BN, ReLU) per level, max-pooling down and
nearest upsampling up with skip connections, one output channel of logits.
Profiles: `paper` = multiplier 1 on 48 x 416; `cpu` = multiplier 0.25 on 48 x 272.
The input must be a multiple of 16 in both sizes (four poolings).
Training: KL(label || prediction) between the label heatmap normalised to sum 1 and
the spatial softmax of the logits; frames whose label is empty (no interacting
neighbour) carry no target and are left out.
At run time (outside the ONNX graph): softmax, scaled so the map's maximum is 1; a
detection is selected when the map's maximum inside its box reaches the threshold.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cbc_sim.errors import InputError

PAPER_FILTERS = (32, 64, 128, 256, 512)
PAPER_KERNELS = (3, 3, 3, 5, 5)


@dataclass
class AttentionConfig:
    width_multiplier: float = 0.25
    input_height: int = 48
    input_width: int = 272
    lr: float = 2e-3
    batch_size: int = 16
    epochs: int = 30
    seed: int = 0

    @staticmethod
    def profile(name: str) -> "AttentionConfig":
        if name == "cpu":
            return AttentionConfig()
        if name == "paper":
            return AttentionConfig(width_multiplier=1.0, input_width=416)
        raise ValueError(f"unknown attention profile {name!r} (cpu | paper)")

    @property
    def filters(self) -> tuple:
        return tuple(max(4, int(round(f * self.width_multiplier))) for f in PAPER_FILTERS)

    def to_dict(self) -> dict:
        return asdict(self)


def build_unet(config: AttentionConfig):
    import torch
    import torch.nn as nn

    def double(cin, cout, k):
        return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True),
                             nn.Conv2d(cout, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True))

    f, k = config.filters, PAPER_KERNELS

    class UNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.down = nn.ModuleList([double(3 if i == 0 else f[i - 1], f[i], k[i]) for i in range(5)])
            self.up = nn.ModuleList([double(f[i] + f[i + 1], f[i], k[i]) for i in range(4)])
            self.pool = nn.MaxPool2d(2)
            self.upsample = nn.Upsample(scale_factor=2, mode="nearest")
            self.out = nn.Conv2d(f[0], 1, 1)

        def forward(self, x):
            """x [B, 3, H, W] in 0-255 -> logits [B, 1, H, W]."""
            skips, h = [], x / 255.0
            for i, layer in enumerate(self.down):
                h = layer(h)
                if i < 4:
                    skips.append(h)
                    h = self.pool(h)
            for i in reversed(range(4)):
                h = self.up[i](torch.cat([skips[i], self.upsample(h)], 1))
            return self.out(h)

    return UNet()


def attention_map(logits: np.ndarray) -> np.ndarray:
    """Spatial softmax scaled so that each map's maximum is 1: [B, H, W]."""
    z = logits.reshape(logits.shape[0], -1)
    z = z - z.max(1, keepdims=True)
    p = np.exp(z)
    p /= p.max(1, keepdims=True)
    return p.reshape(logits.shape[0], *logits.shape[-2:])


def box_attention(att: np.ndarray, boxes_pano: np.ndarray, panorama_size: tuple) -> np.ndarray:
    """Max of the attention map inside each panorama box (map scaled to the panorama)."""
    h, w = att.shape
    H, W = panorama_size
    out = np.zeros(len(boxes_pano))
    for k, (u0, v0, u1, v1) in enumerate(np.asarray(boxes_pano, float).reshape(-1, 4)):
        a0, a1 = int(np.clip(np.floor(u0 * w / W), 0, w - 1)), int(np.clip(np.ceil(u1 * w / W), 1, w))
        b0, b1 = int(np.clip(np.floor(v0 * h / H), 0, h - 1)), int(np.clip(np.ceil(v1 * h / H), 1, h))
        out[k] = att[b0:max(b1, b0 + 1), a0:max(a1, a0 + 1)].max()
    return out


def kl_loss(logits, target):
    """KL(target || softmax(logits)) per sample, mean over the batch; target sums to 1."""
    import torch
    logq = torch.log_softmax(logits.flatten(1), 1)
    t = target.flatten(1)
    return (t * (torch.log(t.clamp_min(1e-12)) - logq)).sum(1).mean()


def train_attention(labels_path: Path, out: Path, profile: str, use: str = "graph", epochs: int | None = None,
                    seed: int = 0, progress: bool = True, command: str = "") -> dict:
    import torch
    torch.set_num_threads(os.cpu_count() or 1)
    torch.manual_seed(seed)
    config = AttentionConfig.profile(profile)
    if epochs is not None:
        config.epochs = epochs
    data = np.load(labels_path / "labels.npz" if Path(labels_path).is_dir() else labels_path)
    frames, heat = data["frames"], data[f"heat_{use}"].astype(np.float32)
    if frames.shape[1:3] != (config.input_height, config.input_width):
        raise InputError(labels_path, "frames", f"{frames.shape[2]}x{frames.shape[1]} frames, but the {profile} "
                         f"profile takes {config.input_width}x{config.input_height}")
    keep = heat.reshape(len(heat), -1).sum(1) > 1e-3
    frames, heat = frames[keep], heat[keep]
    if len(frames) < 8:
        raise InputError(labels_path, f"heat_{use}", f"only {len(frames)} frames with an interacting neighbour")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(frames))
    n_val = max(1, len(order) // 10)
    val, tr = order[:n_val], order[n_val:]
    target = heat / heat.reshape(len(heat), -1).sum(1)[:, None, None]
    x = torch.from_numpy(frames.transpose(0, 3, 1, 2).astype(np.float32))
    y = torch.from_numpy(target[:, None])
    net = build_unet(config)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=1e-4)
    steps = config.epochs * ((len(tr) + config.batch_size - 1) // config.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=steps)
    t0 = time.monotonic()
    from tqdm import tqdm
    bar = tqdm(range(config.epochs), desc="attention epochs", disable=not progress, dynamic_ncols=True)
    val_kl = float("nan")
    for _ in bar:
        net.train()
        perm = rng.permutation(tr)
        for s in range(0, len(perm), config.batch_size):
            b = perm[s:s + config.batch_size]
            xb, yb = x[b], y[b]
            if rng.random() < 0.5:
                xb, yb = xb.flip(-1), yb.flip(-1)
            loss = kl_loss(net(xb), yb)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        net.eval()
        with torch.no_grad():
            val_kl = float(kl_loss(net(x[val]), y[val]))
        bar.set_postfix(val_kl=f"{val_kl:.3f}")
    out.mkdir(parents=True, exist_ok=True)
    torch.save({"config": config.to_dict(), "state_dict": net.state_dict(), "profile": profile, "labels": use},
               out / "attention.pt")
    export_attention(out)
    meta = {"val_kl": val_kl, "train_frames": int(len(tr)), "seconds": time.monotonic() - t0, "labels": use,
            "profile": profile, "epochs": config.epochs, "seed": seed, "command": command}
    (out / "train.json").write_text(json.dumps(meta, indent=1))
    return meta


def export_attention(run: Path) -> Path:
    """RUN/attention.onnx from RUN/attention.pt (see onnx_runtime.export_onnx)."""
    import torch

    from .onnx_runtime import export_onnx
    ck = torch.load(run / "attention.pt", map_location="cpu", weights_only=False)
    config = AttentionConfig(**ck["config"])
    net = build_unet(config)
    net.load_state_dict(ck["state_dict"])
    return export_onnx(net, (3, config.input_height, config.input_width), run / "attention.onnx", "logits",
                       {"cbc_model": "attention", "profile": ck["profile"], "config": json.dumps(config.to_dict())})


class OnnxAttention:
    def __init__(self, path: Path | str, threads: int = 1) -> None:
        from .onnx_runtime import OnnxModel
        self.model = OnnxModel(path, threads, "cbc attention train --labels DIR --out models/attention",
                               kind="attention")
        self.config = AttentionConfig(**self.model.config)

    def __call__(self, attention_input: np.ndarray) -> np.ndarray:
        """[h, w, 3] uint8 -> attention map [h, w] in [0, 1] (max 1)."""
        x = attention_input.transpose(2, 0, 1)[None].astype(np.float32)
        return attention_map(self.model(x)[:, 0])[0]
