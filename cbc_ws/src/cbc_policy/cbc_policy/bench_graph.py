"""`cbc bench graph`: every graph-inference method on the same data, split and metric.

Learned methods (GVAE, dNRI, NRI, GAT, IMMA, GST) are trained with the same data, epochs and
batch size for each of `--seeds` seeds; the table gives pooled test precision /
recall / F1 as mean +- std over seeds, and the budget (training simulations, epochs,
wall time per seed, machine) beside each row.  VAEs use argmax edges; score-based
methods (GAT, IMMA and GST attention, velocity correlation, the distance oracle) get the threshold
maximising validation F1.  The two oracles are upper bounds, not baselines: the distance
oracle for range rules, the expert-law oracle (it knows the simulator's law) for any method
that explains velocities by interactions.  The pair-law consensus (`pair_law.py`) is not an
oracle: it fits a pairwise strength w(d) and every row's neighbour subset from the training
split's trajectories alone (no graph labels), in a basis of distance powers that holds the
simulator's law.  It counts as a baseline, not as an upper bound.
Writes bench_graph.md / .json and f1_vs_agents.png.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.results import machine_info, results_dir, write_results

from .edge_metric import best_threshold, count_edges, counts_by_agent_number

LEARNED_METHODS = ("gvae", "gvae_exact", "dnri", "nri", "gat", "imma", "gst")
SCORE_METHODS = ("pair_law", "velocity_correlation", "distance_oracle", "expert_law_oracle", "all_positive")
ORACLES = ("distance_oracle", "expert_law_oracle")
LABELS = {"gvae": "GVAE (ours)",
          "gvae_exact": "GVAE, pair-law decoder, exact-posterior fit (not the paper's training)",
          "dnri": "dNRI", "nri": "NRI", "gat": "GAT (attention)",
          "imma": "IMMA (multiplex attention)", "gst": "GST (Gumbel social transformer)",
          "velocity_correlation": "velocity correlation", "distance_oracle": "distance oracle (upper bound, range)",
          "expert_law_oracle": "expert-law oracle (upper bound: knows the law)",
          "pair_law": "pair-law consensus (no labels, not a network)", "all_positive": "all positive"}
THRESHOLDED = {"gat", "imma", "gst", "velocity_correlation", "distance_oracle"}


def train_config(method: str, epochs: int | None, seed: int):
    from .baselines import BaselineConfig
    from .gvae import GVAEConfig
    cfg = GVAEConfig.preset("cpu") if method.startswith("gvae") else BaselineConfig()
    if method == "gvae_exact":
        cfg.posterior_fit = "exact"
    if epochs is not None:
        cfg.epochs = epochs
    cfg.seed = seed
    return cfg


def run_learned(method: str, seed: int, data: dict, run_dir: Path, epochs: int | None, reuse: bool) -> dict:
    import torch

    from .graph_training import build_model, model_from_checkpoint, predict_edges, train
    cfg = train_config(method, epochs, seed)
    done = run_dir / "done.json"
    if reuse and done.exists() and json.loads(done.read_text()).get("config") == cfg.to_dict():
        seconds = json.loads(done.read_text())["seconds"]
    else:
        torch.manual_seed(seed)
        model = build_model("gvae" if method.startswith("gvae") else method, cfg.to_dict())
        meta = {"max_agents": data["train"].n_agents, "dt_s": data["train"].dt}
        res = train(model, cfg, data["train"], data["val"], run_dir, progress=True, meta=meta)
        seconds = res.seconds
        done.write_text(json.dumps({"config": cfg.to_dict(), "seconds": seconds}))
    model, _ = model_from_checkpoint(run_dir / "best.pt")
    val_scores = predict_edges(model, data["val"])
    test_scores = predict_edges(model, data["test"])
    th = best_threshold(val_scores, data["val"].adj, data["val"].mask) if method in THRESHOLDED else 0.5
    return {"scores": test_scores, "threshold": th, "seconds": seconds, "epochs": cfg.epochs}


def run_scores(method: str, data: dict) -> dict:
    from .baselines import distance_scores, expert_law_scores, velocity_correlation_scores
    t0 = time.monotonic()
    if method == "all_positive":
        s = np.ones(data["test"].adj.shape, np.float32)
        return {"scores": s, "threshold": 0.5, "seconds": 0.0, "epochs": 0}
    if method == "pair_law":                # fitted on the training split; binary scores
        from .pair_law import fit_pair_law
        train = data["train"]
        try:
            law = fit_pair_law(train.pos, train.vel, train.mask, seed=0)
        except ValueError as exc:
            from cbc_sim.errors import InputError
            raise InputError(train.path, "vel", str(exc)) from None
        test = data["test"]
        adj, _ = law.neighbours(test.pos, test.vel, test.mask)
        return {"scores": adj, "threshold": 0.5, "seconds": time.monotonic() - t0, "epochs": 0,
                "law": law.to_dict()}
    if method == "expert_law_oracle":       # binary scores: no threshold to choose
        test = data["test"]
        try:
            s = expert_law_scores(test.pos, test.vel, test.mask, test.meta.get("params"))
        except ValueError as exc:
            from cbc_sim.errors import InputError
            raise InputError(test.path, "meta", str(exc)) from None
        return {"scores": s, "threshold": 0.5, "seconds": time.monotonic() - t0, "epochs": 0}
    fn = (lambda tr: velocity_correlation_scores(tr.vel, tr.mask)) if method == "velocity_correlation" \
        else (lambda tr: distance_scores(tr.pos, tr.mask))
    val = fn(data["val"])
    th = best_threshold(val, data["val"].adj, data["val"].mask)
    return {"scores": fn(data["test"]), "threshold": th, "seconds": time.monotonic() - t0, "epochs": 0}


def summarise(results: list, test) -> dict:
    """results: one dict per seed -> mean/std of P/R/F1, counts, per-agent-number F1."""
    per_seed, per_n = [], {}
    for r in results:
        pred = r["scores"] > r["threshold"]
        c = count_edges(pred, test.adj, test.mask)
        per_seed.append(c.as_dict() | {"threshold": r["threshold"], "seconds": r["seconds"]})
        for n, cn in counts_by_agent_number(pred, test.adj, test.mask).items():
            per_n.setdefault(n, []).append(cn.f1)
    out = {"seeds": per_seed, "epochs": results[0]["epochs"],
           **({"law": results[0]["law"]} if "law" in results[0] else {}),
           "seconds_per_seed": float(np.mean([r["seconds"] for r in results]))}
    for k in ("precision", "recall", "f1"):
        vals = [s[k] for s in per_seed]
        out[k] = float(np.mean(vals))
        out[k + "_std"] = float(np.std(vals))
    out["f1_by_agents"] = {int(n): [float(np.mean(v)), float(np.std(v))] for n, v in sorted(per_n.items())}
    return out


def plot_f1_vs_agents(out: Path, summary: dict, baseline: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for method in ("gvae", "gvae_exact", baseline):
        if method not in summary:
            continue
        ns = sorted(summary[method]["f1_by_agents"])
        mean = [summary[method]["f1_by_agents"][n][0] for n in ns]
        std = [summary[method]["f1_by_agents"][n][1] for n in ns]
        ax.errorbar(ns, mean, yerr=std, marker="o", capsize=3, label=LABELS[method])
    ax.set_xlabel("agents per simulation")
    ax.set_ylabel("edge F1 (test)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "f1_vs_agents.png", dpi=110)
    plt.close(fig)


def run(args) -> int:
    import torch

    from cbc_sim.dataset import load_dataset
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    data = load_dataset(args.data)
    out = results_dir("bench_graph", args.results)
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in LEARNED_METHODS + SCORE_METHODS]
    if unknown:
        from cbc_sim.errors import ConfigError
        raise ConfigError("--methods", ",".join(unknown), "names from " + ", ".join(LEARNED_METHODS + SCORE_METHODS))
    summary = {}
    for method in methods:
        if method in LEARNED_METHODS:
            runs = [run_learned(method, seed, data, out / "runs" / f"{method}_seed{seed}", args.epochs, args.reuse)
                    for seed in range(args.seeds)]
        else:
            runs = [run_scores(method, data)]
        summary[method] = summarise(runs, data["test"])
        s = summary[method]
        print(f"{LABELS[method]}: P {s['precision']:.3f} R {s['recall']:.3f} F1 {s['f1']:.3f} +- {s['f1_std']:.3f}",
              flush=True)
    baselines = [m for m in summary if m not in ("gvae", "gvae_exact", "all_positive") + ORACLES]
    strongest = max(baselines, key=lambda m: summary[m]["f1"]) if baselines else None
    plot_f1_vs_agents(out, summary, strongest)
    info = machine_info()
    n_train = data["train"].n_sims
    rows = []
    for m, s in summary.items():
        seeds = len(s["seeds"])
        pm = lambda k: f"{100 * s[k]:.1f} +- {100 * s[k + '_std']:.1f}" if seeds > 1 else f"{100 * s[k]:.1f}"
        if m in LEARNED_METHODS:
            budget = f"{n_train} sims x {s['epochs']} epochs, {s['seconds_per_seed'] / 60:.1f} min/seed"
        elif m == "pair_law":
            budget = f"fit on the train split without labels, then search: {s['seconds_per_seed']:.0f} s"
        else:
            budget = "no training"
        rows.append([LABELS[m], pm("precision"), pm("recall"), pm("f1"), seeds, budget])
    ns = sorted({n for s in summary.values() for n in s["f1_by_agents"]})
    by_n_rows = [[LABELS[m]] + [f"{100 * s['f1_by_agents'][n][0]:.1f}" if n in s["f1_by_agents"] else "-" for n in ns]
                 for m, s in summary.items()]
    notes = (f"Data: {args.data} ({data['train'].n_sims}/{data['val'].n_sims}/{data['test'].n_sims} sims, "
             f"{data['test'].n_steps} steps, 3 rules mixed). Budget machine: {info['cpu']}, {info['cores']} cores. "
             "Pooled counts over every (simulation, step, i != j) of the test split. "
             f"Strongest baseline (plotted): {LABELS[strongest] if strongest else '-'}. "
             "Paper (Table I): GVAE 91.2 / 73.8 / 78.0, dNRI 84.6 / 53.5 / 65.5, velocity correlation "
             "67.9 / 58.4 / 62.7, GAT 55.4 F1, NRI 47.6 F1.")
    write_results("bench_graph", "cbc bench graph: interaction-graph inference (edge precision / recall / F1, %)",
                  [("Test split, pooled", ["method", "precision", "recall", "F1", "seeds", "budget"], rows),
                   ("F1 by agent number (test, mean over seeds)", ["method"] + [str(n) for n in ns], by_n_rows)],
                  {"summary": {m: {k: v for k, v in s.items()} for m, s in summary.items()},
                   "data": str(args.data), "strongest_baseline": strongest}, args.results, notes)
    return 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench graph", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--data", required=True, help="dataset directory (cbc sim dataset)")
    p.add_argument("--methods", default=",".join(LEARNED_METHODS + SCORE_METHODS), help="comma-separated methods")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per learned method")
    p.add_argument("--epochs", type=int, default=None, help="override every learned method's epochs")
    p.add_argument("--reuse", action="store_true", help="reuse finished runs with the same config")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
