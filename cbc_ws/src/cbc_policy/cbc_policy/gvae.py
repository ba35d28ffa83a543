"""The graph variational autoencoder (GVAE) that infers who interacts with whom.

Input: trajectories x [B, T, N, 4] = (position m, velocity m/s) per agent and step,
with a mask [B, N] of present agents.  Output: per step and ordered pair (i, j) the
probability that agent i takes agent j into its action.

Encoder (per step, then over time)
  f_i   = MLP(normalised state of i)                              node embedding
  g_i   = MLP(f_i || mean_j h(f_i || f_j - f_i))                  edge convolution over all agents
  e_ij  = MLP([q_i^h . k_j^h / sqrt(d)]_h=1..H)                   multi-head dot-product attention
          q = W_q g, k = W_k g with W_q != W_k, so e_ij != e_ji: directed graphs (K-nearest)
          can be learned.  The edge embedding is the vector of the H heads' scores.
  prior     logits_t = Linear(forward LSTM over e_ij, up to t)     learned prior p(z_t | x_<=t)
  posterior logits_t = Linear(forward || backward LSTM)            q(z_t | x_1..T)
Sampling: Gumbel-softmax, temperature 0.5, over 2 edge types; type 0 = no interaction
(sends no message), type 1 = interaction; hard samples with straight-through gradients.
Decoder: weighted edge convolution m_i = sum_j z_ij MLP(x_i || x_j - x_i || |p_j - p_i|), then
a graph GRU over time that predicts the next state x_{t+1} = x_t + MLP(GRU(x_t || m_i)).
The step-(t+1) state is explained with the graph of step t+1: the velocity in a state is the
action taken under that step's graph, and 73% of the velocity-change energy of the flocking
data happens at the 3% of steps where a follower's neighbour set changes, which a decoder
using step t's graph cannot explain (measured on the default dataset).
Loss: Gaussian NLL of the next states with sigma^2 = 5e-5 (on normalised states) plus
KL(posterior || learned prior), both per present agent.
Warm-up (a training schedule, not part of the model): for the first `prior_warmup_epochs`
the posterior's KL is taken to a uniform prior while the learned prior is fitted to the
detached posterior.  Without it the posterior collapses to "no interaction" within the
first epoch (the untrained decoder's messages only add error, and a learned prior follows
the posterior down), and the decoder then learns to predict without any messages.

Normalisation is part of the model: mean/scale buffers fitted on the training data
and saved in the checkpoint, so data in other units or sizes need no preprocessing.
Everything is vectorised over batch, time and agent pairs; the only Python loop is the
decoder GRU over time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

STATE_DIM = 4           # x, y, vx, vy
EDGE_TYPES = 2          # 0 = no interaction, 1 = interaction


@dataclass
class GVAEConfig:
    hidden: int = 256             # MLP and LSTM width
    heads: int = 16               # attention heads = edge-embedding size
    sigma2: float = 5e-5          # decoder output variance (normalised units)
    tau: float = 0.5              # Gumbel-softmax temperature
    lr: float = 1e-3
    batch_size: int = 64
    epochs: int = 100
    window: int = 0               # train on random windows of this many steps (0 = whole sequences)
    prior_warmup_epochs: int = 5  # KL to a uniform prior first (see the module docstring)
    teacher_every: int = 10       # decoder sees the ground truth every this many steps
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    seed: int = 0

    @staticmethod
    def preset(name: str) -> "GVAEConfig":
        if name == "paper":       # the paper's hyper-parameters (50K simulations, 100 epochs)
            return GVAEConfig()
        if name == "cpu":         # finishes on the default dataset in < 15 min on 2 CPU cores
            return GVAEConfig(hidden=64, heads=16, batch_size=32, epochs=12, window=20, prior_warmup_epochs=3)
        raise ValueError(f"unknown preset {name!r} (cpu | paper)")

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(sizes: list, final_act: bool = True) -> nn.Sequential:
    layers = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2 or final_act:
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


class Normalizer(nn.Module):
    """x_norm = ((p - p_mean) / p_scale, v / v_scale), one isotropic scale per quantity."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("pos_mean", torch.zeros(2))
        self.register_buffer("pos_scale", torch.ones(()))
        self.register_buffer("vel_scale", torch.ones(()))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, mask: torch.Tensor) -> None:
        present = mask[:, None, :].expand(x.shape[:3])
        pos, vel = x[..., :2][present], x[..., 2:][present]
        self.pos_mean.copy_(pos.mean(0))
        self.pos_scale.copy_((pos - pos.mean(0)).std().clamp_min(1e-6))
        self.vel_scale.copy_(vel.std().clamp_min(1e-6))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([(x[..., :2] - self.pos_mean) / self.pos_scale, x[..., 2:] / self.vel_scale], -1)


def pair_mask(mask: torch.Tensor) -> torch.Tensor:
    """[B, N, N] bool: i != j and both present."""
    n = mask.shape[-1]
    eye = torch.eye(n, dtype=torch.bool, device=mask.device)
    return mask[:, :, None] & mask[:, None, :] & ~eye


def pairs(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """f [..., N, D] -> (f_i, f_j) broadcast to [..., N, N, D] (row i, column j)."""
    n = f.shape[-2]
    fi = f.unsqueeze(-2).expand(*f.shape[:-1], n, f.shape[-1])
    fj = f.unsqueeze(-3).expand(*f.shape[:-2], n, n, f.shape[-1])
    return fi, fj


class TemporalEdgeLogits(nn.Module):
    """Edge logits over time: forward LSTM for the learned prior, forward + backward for the
    posterior (as in dNRI).  Runs on the valid edges only, packed into one batch."""

    def __init__(self, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.forward_lstm = nn.LSTM(in_dim, hidden, batch_first=True)
        self.backward_lstm = nn.LSTM(in_dim, hidden, batch_first=True)
        self.prior_head = nn.Linear(hidden, EDGE_TYPES)
        self.posterior_head = mlp([2 * hidden, hidden, EDGE_TYPES], final_act=False)

    def forward(self, edge_emb: torch.Tensor, valid: torch.Tensor):
        """edge_emb [B, T, N, N, D], valid [B, N, N] -> (prior, posterior) logits [B, T, N, N, 2]."""
        b, t, n, _, d = edge_emb.shape
        seq = edge_emb.permute(0, 2, 3, 1, 4)[valid]                      # [E, T, D]
        fwd, _ = self.forward_lstm(seq)
        bwd, _ = self.backward_lstm(seq.flip(1))
        bwd = bwd.flip(1)
        prior = self.prior_head(fwd)
        post = self.posterior_head(torch.cat([fwd, bwd], -1))
        out_prior = edge_emb.new_zeros(b, n, n, t, EDGE_TYPES)
        out_post = edge_emb.new_zeros(b, n, n, t, EDGE_TYPES)
        out_prior[valid] = prior
        out_post[valid] = post
        return out_prior.permute(0, 3, 1, 2, 4), out_post.permute(0, 3, 1, 2, 4)


class EdgeConvAttentionEncoder(nn.Module):
    """Per-step edge embeddings: node MLP, one edge convolution, multi-head dot products."""

    def __init__(self, hidden: int, heads: int) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(f"hidden ({hidden}) must be a multiple of heads ({heads})")
        self.heads = heads
        self.node = mlp([STATE_DIM, hidden, hidden])
        self.edge = mlp([2 * hidden, hidden, hidden])
        self.update = mlp([2 * hidden, hidden, hidden])
        self.query = nn.Linear(hidden, hidden)
        self.key = nn.Linear(hidden, hidden)

    def forward(self, xn: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        f = self.node(xn)                                                   # [B, T, N, H]
        fi, fj = pairs(f)
        h = self.edge(torch.cat([fi, fj - fi], -1))                         # [B, T, N, N, H]
        w = valid[:, None, :, :, None].to(h.dtype)
        agg = (h * w).sum(3) / w.sum(3).clamp_min(1.0)
        g = self.update(torch.cat([f, agg], -1))                            # [B, T, N, H]
        b, t, n, hd = g.shape
        q = self.query(g).view(b, t, n, self.heads, hd // self.heads)
        k = self.key(g).view(b, t, n, self.heads, hd // self.heads)
        return torch.einsum("btihd,btjhd->btijh", q, k) / math.sqrt(hd // self.heads)


def relative_features(xn: torch.Tensor) -> torch.Tensor:
    """[x_i || x_j - x_i || |p_j - p_i|] for every ordered pair: [..., N, N, 9]."""
    xi, xj = pairs(xn)
    rel = xj - xi
    return torch.cat([xi, rel, rel[..., :2].norm(dim=-1, keepdim=True)], -1)


class EdgeConvGRUDecoder(nn.Module):
    """x_{t+1} = x_t + MLP(GRU(x_t || sum_j z_ij^{t+1} MLP(pair features of x_t))).

    The ground truth is fed every `teacher_every` steps and the decoder's own prediction
    in between (as NRI's `prediction_steps`): with one-step teacher forcing the GRU's own
    history explains most of a smooth trajectory and the graph matters little; over a
    multi-step rollout only correct interactions keep the prediction on track.
    """

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.message = mlp([2 * STATE_DIM + 1, hidden, hidden])
        self.gru = nn.GRUCell(STATE_DIM + hidden, hidden)
        self.out = mlp([hidden, hidden, STATE_DIM], final_act=False)

    def forward(self, xn: torch.Tensor, weight: torch.Tensor, teacher_every: int = 1) -> torch.Tensor:
        """xn [B, T, N, 4], weight [B, T, N, N] (0 where no edge) -> predictions of x_1..x_{T-1}."""
        b, t, n, _ = xn.shape
        h = xn.new_zeros(b * n, self.hidden)
        preds = []
        state = xn[:, 0]
        for step in range(t - 1):
            if step % teacher_every == 0:
                state = xn[:, step]
            m = self.message(relative_features(state))                       # [B, N, N, H]
            agg = (m * weight[:, step + 1].unsqueeze(-1)).sum(2)             # [B, N, H]
            h = self.gru(torch.cat([state, agg], -1).reshape(b * n, -1), h)
            state = state + self.out(h).view(b, n, STATE_DIM)
            preds.append(state)
        return torch.stack(preds, 1)


def gaussian_nll(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, sigma2: float) -> torch.Tensor:
    """Sum over steps and features of (x - x_hat)^2 / (2 sigma^2), per present agent."""
    w = mask[:, None, :, None].to(pred.dtype)
    return (((pred - target) ** 2) * w).sum() / (2 * sigma2) / mask.sum().clamp_min(1)


def categorical_kl(post_logits: torch.Tensor, prior_logits: torch.Tensor | None, valid: torch.Tensor,
                   mask: torch.Tensor) -> torch.Tensor:
    """KL(q || p) summed over steps and valid edges, per present agent (p uniform when None)."""
    log_q = F.log_softmax(post_logits, -1)
    log_p = F.log_softmax(prior_logits, -1) if prior_logits is not None else -math.log(EDGE_TYPES)
    kl = (log_q.exp() * (log_q - log_p)).sum(-1)                           # [B, T, N, N]
    return (kl * valid[:, None].to(kl.dtype)).sum() / mask.sum().clamp_min(1)


def vae_kl(post_logits: torch.Tensor, prior_logits: torch.Tensor, valid: torch.Tensor, mask: torch.Tensor,
           warmup: bool) -> torch.Tensor:
    """KL(q || learned prior); during warm-up KL(q || uniform) + KL(sg(q) || learned prior)."""
    if not warmup:
        return categorical_kl(post_logits, prior_logits, valid, mask)
    return (categorical_kl(post_logits, None, valid, mask)
            + categorical_kl(post_logits.detach(), prior_logits, valid, mask))


class GVAE(nn.Module):
    name = "gvae"

    def __init__(self, config: GVAEConfig) -> None:
        super().__init__()
        self.config = config
        self.normalizer = Normalizer()
        self.encoder = EdgeConvAttentionEncoder(config.hidden, config.heads)
        self.embed = mlp([config.heads, config.hidden, config.hidden])
        self.temporal = TemporalEdgeLogits(config.hidden, config.hidden)
        self.decoder = EdgeConvGRUDecoder(config.hidden)
        self.warmup = False           # set by the training loop (prior warm-up epochs)

    def edge_logits(self, x: torch.Tensor, mask: torch.Tensor):
        """(prior, posterior) logits [B, T, N, N, 2] from raw trajectories x [B, T, N, 4]."""
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        emb = self.embed(self.encoder(xn, valid))
        return self.temporal(emb, valid)

    def loss(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, dict]:
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        prior, post = self.temporal(self.embed(self.encoder(xn, valid)), valid)
        # Hard (straight-through) samples: soft samples of a bidirectional posterior let the
        # decoder read future information from tiny edge weights (seen: val loss fell while
        # every edge probability went to ~0.01).
        z = F.gumbel_softmax(post, tau=self.config.tau, hard=True)[..., 1]
        z = z * valid[:, None].to(z.dtype)
        pred = self.decoder(xn, z, self.config.teacher_every)
        nll = gaussian_nll(pred, xn[:, 1:], mask, self.config.sigma2)
        kl = vae_kl(post, prior, valid, mask, self.warmup and self.training)
        return nll + kl, {"nll": float(nll.detach()), "kl": float(kl.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """q(z_ij^t = interaction | x) [B, T, N, N]; 0 on invalid pairs."""
        _, post = self.edge_logits(x, mask)
        return F.softmax(post, -1)[..., 1] * pair_mask(mask)[:, None].to(post.dtype)
