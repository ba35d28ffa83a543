"""The graph variational autoencoder (GVAE) that infers who interacts with whom.

Input: trajectories x [B, T, N, 4] = (position m, velocity m/s) per agent and step,
with a mask [B, N] of present agents.  Output: per step and ordered pair (i, j) the
probability that agent i takes agent j into its action.

Encoder (per step, then over time)
  f_i   = MLP(normalised state of i)                              node embedding
  h_ij  = MLP(f_i || f_j - f_i);  g_i = MLP(f_i || mean_j h_ij)   edge convolution over all agents
  e_ij  = MLP([q_i^h . k_j^h / sqrt(d)]_h=1..H || P h_ij)         multi-head dot-product attention
          q = W_q g, k = W_k g with W_q != W_k, so e_ij != e_ji: directed graphs (K-nearest)
          can be learned.  The edge embedding is the H heads' scores plus H projections of
          the pair's own edge-convolution feature h_ij: with the dot products alone the
          posterior could not tell edges apart early in training and moved all edge
          probabilities together (measured: every edge on, or every edge off).
  prior     logits_t = Linear(forward LSTM over e_ij, up to t)     learned prior p(z_t | x_<=t)
  posterior logits_t = MLP(forward || backward LSTM)               q(z_t | x_1..T)
Sampling: Gumbel-softmax, temperature 0.5, over 2 edge types; type 0 = no interaction
(sends no message), type 1 = interaction.  Soft (relaxed) samples, as NRI trains: with hard
straight-through samples the posterior went to "every edge on" within one epoch on the
flocking benchmark and never left it (the decoder adapts to whatever graph it is given,
and the straight-through gradient is too noisy to move single edges).
Decoder (a conditional decoder: it reconstructs each step's velocities from that step's
positions and graph; the flocking data's velocity is an exact function of both):
  u_i(t)   = sum_j z_ij(t) w(|r_ij(t)|) r_ij(t),   r_ij = p_j - p_i  weighted edge convolution
  h_i(t)   = GRU(h_i(t-1), invariants of u_i(t), v_i(t-1), in-degree)  graph GRU
  v_i(t)   = gain(h_i(t)) * u_i(t)
  Each interaction pulls (w > 0) or pushes (w < 0) along the line between the two robots
  with a strength that depends on distance only, and the GRU sets the speed (saturation).
  The messages are rotation-equivariant and carry no velocity, so the decoder cannot
  explain an agent's velocity by persistence or by copying a neighbour: only the right
  neighbour set does.  (A decoder that is also given its own last velocity and may keep
  it when no edge is on explains the followers by persistence better than the young pull
  decoder does, and the posterior learns "no edges" within one epoch: measured validation
  loss 8.9e3 with persistence and all edges off, 7.6e4 for the pull decoder after 8 epochs.)
  The price: an agent that follows its own plan (the leader) is explained by no graph,
  and wrong edges that happen to point along its path are the false positives of its row.
Loss: Gaussian NLL of the velocities of steps 1..T-1 with sigma^2 = 5e-5 (on normalised
states) plus KL(posterior || prior), both per present agent.
Prior schedule (a training schedule, not part of the model): for the first
`prior_warmup_epochs` the posterior's KL is taken to a fixed sparse prior
p(interaction) = `warmup_edge_prior`, while the learned prior is fitted to the detached
posterior; both edge heads start at that same probability.  The sparse prior breaks
the tie in favour of "no interaction" for edges that do not change the reconstruction.
The cpu preset takes the fixed prior for 8 of its 24 epochs (a run that switched to the
learned prior after 3 epochs drifted to every edge on; after 8 the posterior stays put).

What limits it (measured on the flocking benchmark, issue 4 notes have the details): the
graph is in the data (the expert-law oracle of `baselines` recovers it at F1 0.99), and
the objective prefers it (a decoder trained on the true graph gives the true graph a far
lower NLL than every edge on), but training lands in a co-adapted (decoder, graph) pair:
w(d) weakens far away so that wrong far edges cost little.  Neither an exact expectation
over every neighbour subset instead of Gumbel samples, nor a posterior over whole rows,
nor leaving the leader out of the loss, nor hard EM with exact row posteriors moved
validation F1 out of 0.43-0.60.  With the law itself as the decoder, a per-edge
(factorised) posterior reaches F1 0.63 by gradient and a posterior over whole rows 0.88:
the per-edge family also limits what inference can find.  Two runs of this encoder against a
frozen decoder (10 epochs, cpu sizes) split the blame: with a pull decoder trained on the true
graph it reaches validation F1 0.77 (followers' rows P 0.79 R 0.82; the leader's row, outside
the loss, adds false positives); with the exact law as decoder (`pair_law`, fitted without
labels) only 0.55-0.60, because a near-deterministic likelihood gives the relaxed samples poor
gradients.  So a right decoder is needed but not enough.  The law itself is found without
labels by a consensus search (`pair_law.fit_pair_law`, F1 0.99 on the same data).
A good start does not rescue the ELBO either (2026-12-18, one seed each, cpu sizes, validation
split; exploration scripts, not in the tree): with 6 epochs that fit the encoder to the law's
exact posterior and this decoder to the law's graph (F1 0.84), the ELBO then moved the graph to
F1 0.66-0.74 (precision 0.51-0.62) while the validation loss fell from 1.44e5 to 0.67e5: the
objective prefers extra edges that this decoder uses to fit what it cannot explain (the 27% of
rows with no true edge, the leaders' above all, cost 43,000 of its 47,000 NLL per agent on the
law's graph).  Given the own velocity on rows with no edge, the ELBO turned every edge off within
one epoch, both with this decoder and with the law itself frozen as decoder.  With the law, the
NLL per agent is 14 on the law's graph, 8,951 with every edge off (persistence) and 171,779 on
the mode of the F1-0.86 posterior it started from: at sigma^2 = 5e-5 a per-edge posterior that is
right on 86% of edges reconstructs twenty times worse than none, so the relaxed samples lead
the posterior to no edges, not to the right ones.

Exact-posterior variant (`posterior_fit = "exact"`, not the paper's scheme; `cbc gvae train
--posterior-fit exact`, row "gvae_exact" of `cbc bench graph`): the same encoder and prior, but
the decoder is the pair law fitted without labels (PairLawDecoder), and instead of the
reparameterised ELBO the posterior is fitted by cross-entropy to the decoder's exact posterior,
enumerated per row (amortised inference of a known posterior, as in wake-sleep); the learned
prior is fitted to the posterior.  Measured against the ELBO with the same frozen decoder, on
the flocking benchmark's validation split: F1 0.86 after 6 epochs, against 0.53-0.60.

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

from .pair_law import BASIS, PairLaw, fit_pair_law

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
    prior_warmup_epochs: int = 5  # KL to a fixed sparse prior first (see the module docstring)
    warmup_edge_prior: float = 0.1  # p(interaction) of that prior and of the untrained edge heads
    far_pull: bool = False        # w(d) tends to a learned constant > 0 far away (PullGRUDecoder; off in presets)
    posterior_fit: str = "elbo"   # "elbo" (the paper's) | "exact": pair-law decoder, posterior fitted to its exact posterior
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    seed: int = 0

    @staticmethod
    def preset(name: str) -> "GVAEConfig":
        if name == "paper":       # the paper's hyper-parameters (50K simulations, 100 epochs)
            return GVAEConfig()
        if name == "cpu":         # finishes on the default dataset in < 15 min on 2 CPU cores
            return GVAEConfig(hidden=64, heads=16, batch_size=16, epochs=24, window=20, prior_warmup_epochs=8)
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
    """Per-step edge embeddings: node MLP, one edge convolution, multi-head dot products
    plus a projection of each pair's edge-convolution feature."""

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
        self.pair = nn.Linear(hidden, heads)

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
        dots = torch.einsum("btihd,btjhd->btijh", q, k) / math.sqrt(hd // self.heads)
        return torch.cat([dots, self.pair(h)], -1)                          # [B, T, N, N, 2 heads]


def relative_features(xn: torch.Tensor) -> torch.Tensor:
    """[x_i || x_j - x_i || |p_j - p_i|] for every ordered pair: [..., N, N, 9] (the baselines' messages)."""
    xi, xj = pairs(xn)
    rel = xj - xi
    return torch.cat([xi, rel, rel[..., :2].norm(dim=-1, keepdim=True)], -1)


class PullGRUDecoder(nn.Module):
    """v_i(t) = gain_i(t) * sum_j z_ij(t) w(|r_ij(t)|) r_ij(t), gain from a GRU over time.

    Predicts the velocities of steps 1..T-1 (step 0 has no previous velocity for the GRU's
    features).  Positions come from the data at every step (teacher forcing): the flocking
    law maps positions and graph to velocity exactly, so there is nothing to roll out.
    """

    def __init__(self, hidden: int, far_pull: bool = False) -> None:
        super().__init__()
        self.hidden = hidden
        self.strength = mlp([2, hidden, hidden, 1], final_act=False)       # w(d) from (d, 1/d)
        # far_pull: w(d) = softplus(far) + strength(d) * exp(-d), so a far interaction cannot
        # be switched off by the decoder (the flocking law's w tends to a constant).  Off in the
        # presets.  `cbc bench graph` with it on (3 seeds, 24 epochs): test P / R / F1 42.6 /
        # 64.7 / 51.4 +- 1.5 against 39.4 / 81.4 / 51.8 +- 5.6 off: no seed fell into "every
        # edge on" (off, one of three did, and so did the demo's run), but the lower recall
        # cost the cloned policy (`cbc bench policy`, its seed-0 graph: 9 of 10 episodes
        # diverged, against 1 with the committed model).
        self.far = nn.Parameter(torch.tensor(0.5)) if far_pull else None
        self.gru = nn.GRUCell(4, hidden)
        self.gain = mlp([hidden, hidden, 1], final_act=False)

    def forward(self, xn: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """xn [B, T, N, 4], weight [B, T, N, N] (0 where no edge) -> velocities [B, T-1, N, 2]."""
        b, t, n, _ = xn.shape
        weight = weight[:, 1:]                                              # steps 1..T-1 only
        pi, pj = pairs(xn[:, 1:, :, :2])
        r = pj - pi                                                         # [B, T-1, N, N, 2]
        d = r.norm(dim=-1, keepdim=True)
        # 1/d lets a small net express the steep close-range repulsion.
        w = self.strength(torch.cat([d, 1.0 / (d + 0.01)], -1))
        if self.far is not None:
            w = F.softplus(self.far) + w * torch.exp(-d)
        u = (weight.unsqueeze(-1) * w * r).sum(3)                           # [B, T-1, N, 2]
        v_prev = xn[:, :-1, :, 2:]
        u_norm, v_norm = u.norm(dim=-1, keepdim=True), v_prev.norm(dim=-1, keepdim=True)
        cos = (u * v_prev).sum(-1, keepdim=True) / (u_norm * v_norm + 1e-6)
        degree = weight.sum(-1, keepdim=True)
        # Rotation-invariant GRU inputs: the prediction stays equivariant.
        feats = torch.cat([torch.log1p(u_norm), v_norm, cos, torch.log1p(degree)], -1)
        h = xn.new_zeros(b * n, self.hidden)
        preds = []
        for step in range(t - 1):
            h = self.gru(feats[:, step].reshape(b * n, -1), h)
            preds.append(self.gain(h).view(b, n, 1) * u[:, step])
        return torch.stack(preds, 1)


class PairLawDecoder(nn.Module):
    """The pair law of `pair_law.py` as the decoder: v_i = clip(sum_j z_ij w(|r_ij|) r_ij), its
    coefficients fitted on the training split without labels (`fit`) and kept in the checkpoint.

    It is exact enough to enumerate: `exact_posterior` gives, per row, the neighbour subset that
    reproduces the velocity within the law's tolerance, and no edge on a row that no subset
    explains (an outlier likelihood: such a row's posterior is the sparse prior's mode).
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("coef", torch.zeros(len(BASIS), dtype=torch.float64))
        self.register_buffer("max_speed_mps", torch.zeros((), dtype=torch.float64))
        self.register_buffer("tol_mps", torch.zeros((), dtype=torch.float64))

    def law(self) -> PairLaw:
        return PairLaw(self.coef.cpu().numpy(), float(self.max_speed_mps), float(self.tol_mps))

    def fit(self, x: torch.Tensor, mask: torch.Tensor, seed: int) -> None:
        """x [S, T, N, 4] raw (m, m/s), mask [S, N]."""
        xs = x.cpu().double().numpy()
        law = fit_pair_law(xs[..., :2], xs[..., 2:], mask.cpu().numpy(), seed=seed)
        self.coef.copy_(torch.from_numpy(law.coef))
        self.max_speed_mps.fill_(law.max_speed_mps)
        self.tol_mps.fill_(law.tol_mps)

    @torch.no_grad()
    def exact_posterior(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Edges [B, T, N, N] (0/1) of each row's explaining subset, from raw x [B, T, N, 4]."""
        if float(self.max_speed_mps) <= 0:
            raise RuntimeError("the pair-law decoder has no law yet: fit it on the training split first")
        xs = x.cpu().double().numpy()
        adj, _ = self.law().neighbours(xs[..., :2], xs[..., 2:], mask.cpu().numpy())
        return torch.from_numpy(adj).to(x.device, x.dtype)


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


def edge_prior_logits(p_interaction: float) -> torch.Tensor:
    """Logits [no interaction, interaction] of a fixed prior."""
    return torch.tensor([math.log(1.0 - p_interaction), math.log(p_interaction)])


def vae_kl(post_logits: torch.Tensor, prior_logits: torch.Tensor, valid: torch.Tensor, mask: torch.Tensor,
           warmup_prior: float | None) -> torch.Tensor:
    """KL(q || learned prior); during warm-up KL(q || fixed sparse prior) + KL(sg(q) || learned prior)."""
    if warmup_prior is None:
        return categorical_kl(post_logits, prior_logits, valid, mask)
    fixed = edge_prior_logits(warmup_prior).to(post_logits).expand_as(post_logits)
    return (categorical_kl(post_logits, fixed, valid, mask)
            + categorical_kl(post_logits.detach(), prior_logits, valid, mask))


class GVAE(nn.Module):
    name = "gvae"

    def __init__(self, config: GVAEConfig) -> None:
        super().__init__()
        self.config = config
        self.normalizer = Normalizer()
        self.encoder = EdgeConvAttentionEncoder(config.hidden, config.heads)
        self.embed = mlp([2 * config.heads, config.hidden, config.hidden])
        self.temporal = TemporalEdgeLogits(config.hidden, config.hidden)
        if config.posterior_fit not in ("elbo", "exact"):
            raise ValueError(f"posterior_fit {config.posterior_fit!r}: expected 'elbo' or 'exact'")
        self.decoder = (PairLawDecoder() if config.posterior_fit == "exact"
                        else PullGRUDecoder(config.hidden, config.far_pull))
        self.warmup = False           # set by the training loop (prior warm-up epochs)
        with torch.no_grad():         # both edge heads start at the warm-up prior
            start = edge_prior_logits(config.warmup_edge_prior)
            start = start - start[0]
            self.temporal.prior_head.bias.copy_(start)
            self.temporal.posterior_head[-1].bias.copy_(start)

    def edge_logits(self, x: torch.Tensor, mask: torch.Tensor):
        """(prior, posterior) logits [B, T, N, N, 2] from raw trajectories x [B, T, N, 4]."""
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        emb = self.embed(self.encoder(xn, valid))
        return self.temporal(emb, valid)

    def fit_decoder(self, x: torch.Tensor, mask: torch.Tensor) -> None:
        """Before training: the pair-law decoder is fitted on the training split (no labels)."""
        if isinstance(self.decoder, PairLawDecoder):
            self.decoder.fit(x, mask, self.config.seed)

    def loss(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, dict]:
        valid = pair_mask(mask)
        xn = self.normalizer(x)
        prior, post = self.temporal(self.embed(self.encoder(xn, valid)), valid)
        if isinstance(self.decoder, PairLawDecoder):
            # q fitted to the decoder's exact posterior (cross-entropy), the learned prior to q.
            target = self.decoder.exact_posterior(x, mask).long()
            ce = F.cross_entropy(post.reshape(-1, EDGE_TYPES), target.reshape(-1), reduction="none")
            fit = (ce.view(target.shape) * valid[:, None]).sum() / mask.sum().clamp_min(1)
            kl = categorical_kl(post.detach(), prior, valid, mask)
            return fit + kl, {"posterior_fit": float(fit.detach()), "kl": float(kl.detach())}
        z = F.gumbel_softmax(post, tau=self.config.tau, hard=False)[..., 1]
        z = z * valid[:, None].to(z.dtype)
        pred = self.decoder(xn, z)
        nll = gaussian_nll(pred, xn[:, 1:, :, 2:], mask, self.config.sigma2)
        warmup_prior = self.config.warmup_edge_prior if (self.warmup and self.training) else None
        kl = vae_kl(post, prior, valid, mask, warmup_prior)
        return nll + kl, {"nll": float(nll.detach()), "kl": float(kl.detach())}

    forward = loss

    @torch.no_grad()
    def edge_probability(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """q(z_ij^t = interaction | x) [B, T, N, N]; 0 on invalid pairs."""
        _, post = self.edge_logits(x, mask)
        return F.softmax(post, -1)[..., 1] * pair_mask(mask)[:, None].to(post.dtype)
