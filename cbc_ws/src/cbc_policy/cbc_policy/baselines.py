"""Relational-inference baselines, written from their papers, scored on the same data
and split as the GVAE.

Learned (trained with `graph_training.train`, same budget as the GVAE):
  NRI   Kipf et al. 2018, "Neural relational inference for interacting systems":
        one static graph per window from an MLP encoder (node -> edge -> node -> edge
        message passing over the window's trajectories), Markovian MLP decoder, uniform
        prior, soft Gumbel-softmax samples.  The graph is static: it is inferred for
        windows of `window` steps and broadcast over each window's steps.
  dNRI  Graber & Schwing 2020, "Dynamic neural relational inference": per-step MLP
        encoder (node -> edge -> node -> edge), forward LSTM prior and forward+backward
        posterior, recurrent decoder whose messages come from the GRU states, with the
        step-t graph predicting step t+1 as published.
  GAT   Velickovic et al. 2018: a two-layer graph-attention dynamics model trained to
        predict the next state; its first-layer attention weights are the edge scores.
  IMMA  Sun et al. 2022, "Interaction modeling with multiplex attention": `layers` latent
        graphs, each from its own NRI-style MLP encoder over the window and normalised by a
        softmax over each agent's others (an attention: a row sums to 1), so no row can be
        empty; a recurrent decoder sums one message function per layer, weighted by that
        layer's attention; trained on prediction alone (no KL).  Progressive layer training:
        only the first layer sends messages for the first `prior_warmup_epochs` epochs.
        Edge score: the largest layer's weight times the row's number of others (1 = uniform
        attention), so that one threshold serves every agent number.
  GST   Huang et al. 2022, "Learning sparse interaction graphs of partially detected
        pedestrians" (Gumbel social transformer): per step and agent, `heads` categorical
        choices over the others plus a "ghost" (no neighbour), each drawn as a hard
        straight-through Gumbel-softmax sample, so a row holds at most `heads` edges; the
        node transformer attends only to the sampled neighbours, a masked LSTM over time
        predicts the next state.  Node input is the agent's velocity, edge input the pair's
        relative state (translation-invariant, as GST's displacement inputs).  Temperature
        `tau`, annealed to `tau_end` when that is set (GST anneals to 0.33; from 1.0 to 0.33
        it gave a lower edge F1 on the flocking benchmark in 3 of 3 seeds, so the default
        keeps 0.5).  Edge score: the probability that at least one head picks j,
        1 - prod_h (1 - pi_hj).
Not learned:
  velocity correlation: Pearson correlation of i's and j's velocities over a window of
        +-`half_window` steps, maximised over lags 0..`max_lag` (j leading i).
  distance oracle: -|p_j - p_i|; with the threshold picked on validation it is the
        ideal range rule, the upper bound for range-based graphs.
  expert-law oracle: knows the simulator's flocking law and speed limit (from the dataset's
        meta) and, per (simulation, step, agent), picks the neighbour subset whose law
        velocity reproduces the recorded one best; agents no subset reproduces within
        `tol_mps` (the leader, which follows its own path) get no edges.  It needs no
        training and no labels, and it shows how much of the graph the data determines:
        the upper bound for any method that explains velocities by interactions.
  all-positive: every pair interacts.
Score-based methods (GAT, IMMA, GST, correlation, distance) are thresholded with
`edge_metric.best_threshold` on the validation split; the VAEs use argmax (0.5).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .gvae import (EDGE_TYPES, STATE_DIM, Normalizer, TemporalEdgeLogits, categorical_kl, gaussian_nll, mlp,
                   pair_mask, pairs, relative_features, vae_kl)


@dataclass
class BaselineConfig:
    hidden: int = 64
    sigma2: float = 5e-5
    tau: float = 0.5               # Gumbel-softmax temperature (at the first epoch if tau_end is set)
    tau_end: float | None = None   # anneal tau geometrically to this by the last epoch; None: fixed
    lr: float = 1e-3
    batch_size: int = 32
    epochs: int = 12
    window: int = 20
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    seed: int = 0
    prior_warmup_epochs: int = 3
    teacher_every: int = 10
    heads: int = 4                 # GAT's attention heads, GST's edge choices per row
    layers: int = 2                # IMMA's multiplex layers

    def __post_init__(self) -> None:
        if not self.tau > 0 or (self.tau_end is not None and not self.tau_end > 0):
            raise ValueError(f"BaselineConfig: tau ({self.tau}) and tau_end ({self.tau_end}) must be > 0")

    def to_dict(self) -> dict:
        return asdict(self)

    def temperature(self, progress: float) -> float:
        """The Gumbel-softmax temperature at `progress` in [0, 1] of training (the training loop
        sets it per epoch: 0 at the first, 1 at the last).  Geometric, so that each epoch lowers
        tau by the same factor."""
        if self.tau_end is None:
            return self.tau
        return self.tau * (self.tau_end / self.tau) ** min(1.0, max(0.0, progress))


def node_to_edge_to_node_encoder(hidden: int):
    """NRI/dNRI encoder stages: e = MLP(f_i || f_j); g = MLP(mean_j e); e2 = MLP(g_i || g_j || e)."""
    return nn.ModuleDict({
        "edge1": mlp([2 * hidden, hidden, hidden]),
        "node2": mlp([hidden, hidden, hidden]),
        "edge2": mlp([3 * hidden, hidden, hidden]),
    })


def encode_edges(stages: nn.ModuleDict, f: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """f [..., N, H] node features -> edge features [..., N, N, H] (valid: [B, N, N])."""
    fi, fj = pairs(f)
    e = stages["edge1"](torch.cat([fi, fj], -1))
    w = valid.view(valid.shape[0], *([1] * (e.dim() - 4)), *valid.shape[1:], 1).to(e.dtype)
    g = stages["node2"]((e * w).sum(-2) / w.sum(-2).clamp_min(1.0))
    gi, gj = pairs(g)
    return stages["edge2"](torch.cat([gi, gj, e], -1))


def static_graph_per_window(row_graph, xn: torch.Tensor, window: int) -> torch.Tensor:
    """Broadcast a static-graph encoder over a whole sequence: row_graph(xn[:, s:s+w]) ->
    [B, N, N] for consecutive windows of `window` steps (the last one aligned to the end),
    each window's graph given to all of its steps: [B, T, N, N]."""
    t, w = xn.shape[1], min(window, xn.shape[1])
    out = None
    starts = list(range(0, t - w + 1, w))
    if starts[-1] + w < t:
        starts.append(t - w)
    for s in starts:
        graph = row_graph(xn[:, s:s + w])
        if out is None:
            out = graph.new_zeros(graph.shape[0], t, *graph.shape[1:])
        out[:, s:s + w] = graph[:, None]
    return out


def recurrent_decode(xn: torch.Tensor, edge_weights, messages, gru: nn.GRUCell,
                     out: nn.Module, hidden: int, teacher_every: int) -> torch.Tensor:
    """NRI's recurrent decoder: messages from the GRU states, one message function of the
    sequence `messages` per edge layer l, weighted by edge_weights(step) [B, N, N, L].
    Predicts steps 1..T-1, restarted from the data every `teacher_every` steps."""
    b, t, n, _ = xn.shape
    h = xn.new_zeros(b, n, hidden)
    preds, state = [], xn[:, 0]
    for step in range(t - 1):
        if step % teacher_every == 0:
            state = xn[:, step]
        hi, hj = pairs(h)
        hij = torch.cat([hi, hj], -1)
        w = edge_weights(step)
        agg = sum((m(hij) * w[..., k:k + 1]).sum(2) for k, m in enumerate(messages))
        h = gru(torch.cat([state, agg], -1).reshape(b * n, -1), h.reshape(b * n, -1)).view(b, n, -1)
        state = state + out(h)
        preds.append(state)
    return torch.stack(preds, 1)


# --- NRI -------------------------------------------------------------------------------------

class NRI(nn.Module):
    name = "nri"
    progress = 0.0     # share of training done, set per epoch by graph_training.train (tau schedule)

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config
        h, w = config.hidden, config.window
        self.normalizer = Normalizer()
        self.node = mlp([w * STATE_DIM, h, h])
        self.stages = node_to_edge_to_node_encoder(h)
        self.head = nn.Linear(h, EDGE_TYPES)
        self.message = mlp([2 * STATE_DIM + 1, h, h])
        self.out = mlp([STATE_DIM + h, h, STATE_DIM], final_act=False)

    def logits(self, xn: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """One static graph for a window xn [B, W, N, 4] -> [B, N, N, 2]."""
        b, w, n, _ = xn.shape
        if w != self.config.window:
            raise ValueError(f"NRI's MLP encoder takes windows of exactly {self.config.window} steps, got {w}")
        f = self.node(xn.permute(0, 2, 1, 3).reshape(b, n, w * STATE_DIM))
        return self.head(encode_edges(self.stages, f, valid))

    def decode(self, xn: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Markovian MLP decoder, rolled out from the truth every teacher_every steps."""
        preds, state = [], xn[:, 0]
        for step in range(xn.shape[1] - 1):
            if step % self.config.teacher_every == 0:
                state = xn[:, step]
            agg = (self.message(relative_features(state)) * z.unsqueeze(-1)).sum(2)
            state = state + self.out(torch.cat([state, agg], -1))
            preds.append(state)
        return torch.stack(preds, 1)

    def loss(self, x: torch.Tensor, mask: torch.Tensor):
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        logits = self.logits(xn, valid)
        z = F.gumbel_softmax(logits, tau=self.config.temperature(self.progress), hard=False)[..., 1] * valid
        nll = gaussian_nll(self.decode(xn, z), xn[:, 1:], mask, self.config.sigma2)
        kl = categorical_kl(logits[:, None], None, valid, mask)
        return nll + kl, {"nll": float(nll.detach()), "kl": float(kl.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Static graph per window of `window` steps (the last window aligned to the end)."""
        valid = pair_mask(mask)
        return static_graph_per_window(lambda xw: F.softmax(self.logits(xw, valid), -1)[..., 1] * valid,
                                       self.normalizer(x), self.config.window)


# --- dNRI ------------------------------------------------------------------------------------

class DNRI(nn.Module):
    name = "dnri"
    progress = 0.0     # share of training done, set per epoch by graph_training.train (tau schedule)

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config
        h = config.hidden
        self.normalizer = Normalizer()
        self.node = mlp([STATE_DIM, h, h])
        self.stages = node_to_edge_to_node_encoder(h)
        self.temporal = TemporalEdgeLogits(h, h)
        self.message = mlp([2 * h, h, h])
        self.gru = nn.GRUCell(STATE_DIM + h, h)
        self.out = mlp([h, h, STATE_DIM], final_act=False)
        self.warmup = False

    def edge_logits(self, xn: torch.Tensor, valid: torch.Tensor):
        return self.temporal(encode_edges(self.stages, self.node(xn), valid), valid)

    def decode(self, xn: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Recurrent decoder: messages from the GRU states; the step-t graph predicts t+1."""
        return recurrent_decode(xn, lambda step: z[:, step, ..., None], [self.message],
                                self.gru, self.out, self.config.hidden, self.config.teacher_every)

    def loss(self, x: torch.Tensor, mask: torch.Tensor):
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        prior, post = self.edge_logits(xn, valid)
        z = F.gumbel_softmax(post, tau=self.config.temperature(self.progress), hard=False)[..., 1] * valid[:, None]
        nll = gaussian_nll(self.decode(xn, z), xn[:, 1:], mask, self.config.sigma2)
        kl = vae_kl(post, prior, valid, mask, 0.5 if (self.warmup and self.training) else None)  # warm-up: uniform
        return nll + kl, {"nll": float(nll.detach()), "kl": float(kl.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        valid = pair_mask(mask)
        _, post = self.edge_logits(self.normalizer(x), valid)
        return F.softmax(post, -1)[..., 1] * valid[:, None].to(post.dtype)


# --- GAT -------------------------------------------------------------------------------------

class GATLayer(nn.Module):
    def __init__(self, in_dim: int, out_dim: int, heads: int) -> None:
        super().__init__()
        self.heads, self.out_dim = heads, out_dim
        self.proj = nn.Linear(in_dim, heads * out_dim, bias=False)
        self.attn_src = nn.Parameter(torch.randn(heads, out_dim) * 0.1)
        self.attn_dst = nn.Parameter(torch.randn(heads, out_dim) * 0.1)

    def forward(self, h: torch.Tensor, valid: torch.Tensor):
        """h [B, T, N, D], valid [B, N, N] -> (out [B, T, N, heads*out], alpha [B, T, N, N, heads])."""
        b, t, n, _ = h.shape
        wh = self.proj(h).view(b, t, n, self.heads, self.out_dim)
        src = (wh * self.attn_dst).sum(-1)                 # i's part, [B, T, N, heads]
        dst = (wh * self.attn_src).sum(-1)                 # j's part
        e = F.leaky_relu(src[:, :, :, None] + dst[:, :, None, :], 0.2)   # [B, T, N, N, heads]
        allowed = valid[:, None, :, :, None]
        e = e.masked_fill(~allowed, float("-inf"))
        alpha = torch.softmax(e, dim=3).nan_to_num(0.0)    # rows without neighbours -> 0
        out = torch.einsum("btijh,btjhd->btihd", alpha, wh).reshape(b, t, n, -1)
        return F.elu(out), alpha


class GAT(nn.Module):
    name = "gat"

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config
        h, heads = config.hidden, config.heads
        self.normalizer = Normalizer()
        self.embed = mlp([STATE_DIM, h])
        self.layer1 = GATLayer(h, h // heads, heads)
        self.layer2 = GATLayer(h, h // heads, heads)
        self.out = mlp([STATE_DIM + h + h, h, STATE_DIM], final_act=False)

    def _forward(self, xn: torch.Tensor, valid: torch.Tensor):
        e = self.embed(xn)
        h1, alpha = self.layer1(e, valid)
        h2, _ = self.layer2(h1, valid)
        return xn + self.out(torch.cat([xn, e, h2], -1)), alpha

    def loss(self, x: torch.Tensor, mask: torch.Tensor):
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        pred, _ = self._forward(xn[:, :-1], valid)
        nll = gaussian_nll(pred, xn[:, 1:], mask, self.config.sigma2)
        return nll, {"nll": float(nll.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Mean first-layer attention weight alpha_ij over heads (a score, not a probability)."""
        valid = pair_mask(mask)
        _, alpha = self._forward(self.normalizer(x), valid)
        return alpha.mean(-1) * valid[:, None].to(alpha.dtype)


# --- IMMA ------------------------------------------------------------------------------------

class IMMA(nn.Module):
    name = "imma"

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config
        h, w, layers = config.hidden, config.window, config.layers
        self.normalizer = Normalizer()
        self.node = nn.ModuleList([mlp([w * STATE_DIM, h, h]) for _ in range(layers)])
        self.stages = nn.ModuleList([node_to_edge_to_node_encoder(h) for _ in range(layers)])
        self.head = nn.ModuleList([nn.Linear(h, 1) for _ in range(layers)])
        self.message = nn.ModuleList([mlp([2 * h, h, h]) for _ in range(layers)])
        self.gru = nn.GRUCell(STATE_DIM + h, h)
        self.out = mlp([h, h, STATE_DIM], final_act=False)
        self.warmup = False

    def attention(self, xn: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """A window xn [B, W, N, 4] -> each layer's attention [B, N, N, L], every row a softmax
        over the agent's others (rows without others are 0)."""
        b, w, n, _ = xn.shape
        if w != self.config.window:
            raise ValueError(f"IMMA's MLP encoders take windows of exactly {self.config.window} steps, got {w}")
        flat = xn.permute(0, 2, 1, 3).reshape(b, n, w * STATE_DIM)
        layers = []
        for node, stages, head in zip(self.node, self.stages, self.head):
            logit = head(encode_edges(stages, node(flat), valid)).squeeze(-1)
            layers.append(torch.softmax(logit.masked_fill(~valid, float("-inf")), -1).nan_to_num(0.0))
        return torch.stack(layers, -1)

    def loss(self, x: torch.Tensor, mask: torch.Tensor):
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        att = self.attention(xn, valid)
        if self.warmup and self.training:          # progressive layer training: layer 0 first
            att = att * (torch.arange(att.shape[-1], device=att.device) == 0).to(att.dtype)
        pred = recurrent_decode(xn, lambda step: att, self.message, self.gru, self.out,
                                self.config.hidden, self.config.teacher_every)
        nll = gaussian_nll(pred, xn[:, 1:], mask, self.config.sigma2)
        return nll, {"nll": float(nll.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """max over layers of alpha_ij times the row's number of others (a score: 1 = uniform),
        static per window of `window` steps."""
        valid = pair_mask(mask)
        others = valid.sum(-1, keepdim=True).to(x.dtype)
        return static_graph_per_window(lambda xw: self.attention(xw, valid).amax(-1) * others,
                                       self.normalizer(x), self.config.window)


# --- GST -------------------------------------------------------------------------------------

class GST(nn.Module):
    name = "gst"
    progress = 0.0     # share of training done, set per epoch by graph_training.train (tau schedule)

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config
        h, heads = config.hidden, config.heads
        if h % heads:
            raise ValueError(f"GST: hidden ({h}) must be a multiple of heads ({heads})")
        self.normalizer = Normalizer()
        self.node = mlp([2, h, h])                           # velocity
        self.edge = mlp([STATE_DIM + 1, h, h])               # x_j - x_i, |p_j - p_i|
        self.candidate = mlp([3 * h, h, h])
        self.context = nn.MultiheadAttention(h, heads, batch_first=True)
        self.choice = nn.Linear(h, heads)
        self.value = nn.Linear(2 * h, h)
        self.mix = nn.Linear(h, h)
        self.norm1, self.norm2 = nn.LayerNorm(h), nn.LayerNorm(h)
        self.ffn = mlp([h, 2 * h, h], final_act=False)
        self.lstm = nn.LSTM(h, h, batch_first=True)
        self.out = mlp([h, h, STATE_DIM], final_act=False)

    def _features(self, xn: torch.Tensor):
        """Node features [B, T, N, H] and pair features [B, T, N, N, H] (row i, column j)."""
        xi, xj = pairs(xn)
        rel = xj - xi
        return self.node(xn[..., 2:]), self.edge(torch.cat([rel, rel[..., :2].norm(dim=-1, keepdim=True)], -1))

    def choices(self, f: torch.Tensor, e: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Edge selector: per step, agent i and head, logits over its others and the ghost
        (last column) [B, T, N, heads, N + 1]; candidates that are not others are -1e9."""
        b, t, n, h = f.shape
        fi, fj = pairs(f)
        cand = self.candidate(torch.cat([fi, fj, e], -1))                       # [B, T, N, N, H]
        ghost = self.candidate(torch.cat([f, torch.zeros_like(f), torch.zeros_like(f)], -1))
        cand = torch.cat([cand, ghost.unsqueeze(3)], 3)                         # [B, T, N, N+1, H]
        allowed = torch.cat([valid, valid.new_ones(b, n, 1)], -1)              # [B, N, N+1]
        allowed = allowed[:, None].expand(b, t, n, n + 1).reshape(b * t * n, n + 1)
        seq = cand.reshape(b * t * n, n + 1, h)
        ctx, _ = self.context(seq, seq, seq, key_padding_mask=~allowed, need_weights=False)
        logits = self.choice(seq + ctx).masked_fill(~allowed[..., None], -1e9)  # [BTN, N+1, heads]
        return logits.view(b, t, n, n + 1, -1).transpose(3, 4)

    def _predict(self, xn: torch.Tensor, valid: torch.Tensor, mask: torch.Tensor, sample: bool):
        b, t, n, _ = xn.shape
        f, e = self._features(xn)
        logits = self.choices(f, e, valid)
        edges = (F.gumbel_softmax(logits, tau=self.config.temperature(self.progress), hard=True) if sample
                 else F.one_hot(logits.argmax(-1), n + 1).to(xn.dtype))[..., :n]   # the ghost sends nothing
        heads = self.config.heads
        _, fj = pairs(f)
        v = self.value(torch.cat([fj, e], -1)).view(b, t, n, n, heads, -1)      # [B, T, N, N, heads, H/heads]
        msg = torch.einsum("btihj,btijhd->btihd", edges, v).reshape(b, t, n, -1)
        g = self.norm1(f + self.mix(msg))
        g = self.norm2(g + self.ffn(g)) * mask[:, None, :, None].to(g.dtype)
        o, _ = self.lstm(g.permute(0, 2, 1, 3).reshape(b * n, t, -1))
        o = o.view(b, n, t, -1).permute(0, 2, 1, 3)
        return xn + self.out(o), logits

    def loss(self, x: torch.Tensor, mask: torch.Tensor):
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        pred, _ = self._predict(xn[:, :-1], valid, mask, sample=self.training)
        nll = gaussian_nll(pred, xn[:, 1:], mask, self.config.sigma2)
        return nll, {"nll": float(nll.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """P(some head picks j) = 1 - prod_h (1 - pi_hij), per step (a score: thresholded)."""
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        f, e = self._features(xn)
        pi = torch.softmax(self.choices(f, e, valid), -1)[..., :-1]            # [B, T, N, heads, N]
        return (1 - (1 - pi).prod(3)) * valid[:, None].to(pi.dtype)


# --- score-only baselines ------------------------------------------------------------------------

def velocity_correlation_scores(vel: np.ndarray, mask: np.ndarray, half_window: int = 8,
                                max_lag: int = 3) -> np.ndarray:
    """score[s, t, i, j] = max over lags l in 0..max_lag of the Pearson correlation between
    v_i(t') and v_j(t' - l) for t' within +-half_window of t (x and y stacked)."""
    s_, t_, n, _ = vel.shape
    out = np.full((s_, t_, n, n), -1.0, np.float32)
    v = vel.astype(np.float64)
    for lag in range(max_lag + 1):
        vi = v[:, lag:]                                   # [S, T-l, N, 2]
        vj = v[:, :t_ - lag]
        for t in range(t_):
            lo, hi = max(lag, t - half_window), min(t_, t + half_window + 1)
            if hi - lo < 3:
                continue
            a = vi[:, lo - lag:hi - lag]                       # i at t'        [S, L, N, 2]
            b = vj[:, lo - lag:hi - lag]                       # j at t' - lag
            length = a.shape[1]
            a = np.broadcast_to(a[:, :, :, None, :], (s_, length, n, n, 2))
            b = np.broadcast_to(b[:, :, None, :, :], (s_, length, n, n, 2))
            a = a.transpose(0, 1, 4, 2, 3).reshape(s_, 2 * length, n, n)
            b = b.transpose(0, 1, 4, 2, 3).reshape(s_, 2 * length, n, n)
            a = a - a.mean(1, keepdims=True)
            b = b - b.mean(1, keepdims=True)
            corr = (a * b).sum(1) / np.sqrt((a * a).sum(1) * (b * b).sum(1) + 1e-12)
            out[:, t] = np.maximum(out[:, t], corr)
    valid = mask[:, :, None] & mask[:, None, :] & ~np.eye(n, dtype=bool)
    return np.where(valid[:, None], out, -1.0)


def distance_scores(pos: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """-|p_j - p_i| (higher = more likely an edge under a range rule)."""
    d = np.linalg.norm(pos[:, :, None, :, :] - pos[:, :, :, None, :], axis=-1)
    n = pos.shape[2]
    valid = mask[:, :, None] & mask[:, None, :] & ~np.eye(n, dtype=bool)
    return np.where(valid[:, None], -d, -1e9).astype(np.float32)


LEARNED = {"nri": NRI, "dnri": DNRI, "gat": GAT, "imma": IMMA, "gst": GST}


def expert_law_scores(pos: np.ndarray, vel: np.ndarray, mask: np.ndarray, params: dict,
                      tol_mps: float = 1e-3) -> np.ndarray:
    """1.0 on the edges of each row's best-fitting neighbour subset, else 0 [S, T, N, N].

    `params` is the dataset's meta "params" (SimParams.to_dict()): the expert's law
    (`expert`), the speed limit (`robot.max_speed_mps`) and the migration destination
    (`scenario.destination_m`).  The subset search (and its agent limit) is
    `pair_law.best_neighbour_subsets`.
    """
    from cbc_sim.expert import migration_velocity, pair_pulls
    from cbc_sim.params import ExpertParams

    from .pair_law import best_neighbour_subsets
    try:
        expert = ExpertParams(**params["expert"])
        max_speed = float(params["robot"]["max_speed_mps"])
        destination = params.get("scenario", {}).get("destination_m")
    except (KeyError, TypeError) as exc:
        raise ValueError(f"meta.params lacks the expert law ({exc}): expected SimParams.to_dict()") from None
    s_, t_, n, _ = pos.shape
    p = pos.reshape(-1, n, 2).astype(np.float64)
    adj, _ = best_neighbour_subsets(pair_pulls(p, expert), vel.reshape(-1, n, 2).astype(np.float64),
                                    np.repeat(mask, t_, axis=0), max_speed,
                                    offset=migration_velocity(p, destination, expert), tol_mps=tol_mps)
    return adj.reshape(s_, t_, n, n)
