"""`cbc labels` and `cbc attention train|eval|export`: attention labels from bags and the U-Net.

  cbc labels --bag EXPERT_BAG --graph GRAPH_BAG --out DIR     (DIR/labels.npz; graph from cbc gvae infer)
  cbc attention train --labels DIR --out RUN [--profile cpu|paper] [--use graph|truth]
  cbc attention eval --model RUN/attention.onnx --labels DIR   (KL to the labels, peak hit rate)
  cbc attention export --run RUN
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cbc_sim import cli_util

from .attention import OnnxAttention, export_attention, train_attention
from .labels import make_labels


def cmd_labels(args) -> int:
    r = make_labels(Path(args.bag), Path(args.graph) if args.graph else None, Path(args.out), args.lam,
                    args.overwrite, not args.quiet)
    print(f"wrote {args.out}/labels.npz: {r['samples']} frames ({r['profile']} profile), "
          f"{r['with_graph_neighbours']} with neighbours in the graph ({r['graph_source']})")
    return 0


def cmd_train(args) -> int:
    r = train_attention(Path(args.labels), Path(args.out), args.profile, args.use, args.epochs, args.seed, not args.quiet,
                         cli_util.command_line("cbc attention"))
    print(f"attention -> {args.out}: validation KL {r['val_kl']:.3f} on {r['labels']} labels ({r['seconds']:.0f} s)")
    return 0


def evaluate_attention(model: Path, labels: Path, use: str = "graph") -> dict:
    net = OnnxAttention(model)
    data = np.load(Path(labels) / "labels.npz" if Path(labels).is_dir() else labels)
    frames, heat = data["frames"], data[f"heat_{use}"].astype(np.float32)
    keep = heat.reshape(len(heat), -1).sum(1) > 1e-3
    kls, hits = [], []
    for f, h in zip(frames[keep], heat[keep]):
        a = net(f)
        p = h / h.sum()
        q = a / a.sum()
        kls.append(float((p * (np.log(np.maximum(p, 1e-12)) - np.log(np.maximum(q, 1e-12)))).sum()))
        hits.append(float(h.reshape(-1)[np.argmax(a)] > 0.5))       # the map's peak on a labelled blob
    return {"kl": float(np.mean(kls)), "peak_on_label": float(np.mean(hits)), "frames": int(keep.sum()), "labels": use}


def cmd_eval(args) -> int:
    print(json.dumps(evaluate_attention(Path(args.model), Path(args.labels), args.use)))
    return 0


def cmd_export(args) -> int:
    print(f"wrote {export_attention(Path(args.run))}")
    return 0


def labels_main(argv=None) -> int:
    p = cli_util.parser("cbc labels", "Attention labels from an expert bag and a graph bag (see cbc_perception.labels).")
    p.set_defaults(func=cmd_labels)
    p.add_argument("--bag", required=True, help="expert bag with camera frames and /swarm/ground_truth")
    p.add_argument("--graph", default=None, help="bag with /swarm/inferred_graph (cbc gvae infer); "
                   "without it the labels use the true graph")
    p.add_argument("--out", required=True, help="output directory for labels.npz")
    p.add_argument("--lambda", dest="lam", type=float, default=20.0,
                   help="kernel size s = lambda / d in attention-input pixels (d in m); sigma = s / 6")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return cli_util.run(p, argv)


def build_parser():
    p = cli_util.parser("cbc attention", __doc__)
    sub = cli_util.subparsers(p)
    t = cli_util.add_command(sub, "train", cmd_train, "train the attention U-Net on labels (KL to the label heatmaps)")
    t.add_argument("--labels", required=True, help="directory with labels.npz (cbc labels)")
    t.add_argument("--out", required=True, help="run directory (attention.pt, attention.onnx, train.json)")
    t.add_argument("--profile", default="cpu", choices=["cpu", "paper"], help="network profile")
    t.add_argument("--use", default="graph", choices=["graph", "truth"], help="which labels to imitate")
    t.add_argument("--epochs", type=int, default=None, help="override the profile's epochs")
    t.add_argument("--seed", type=int, default=0, help="training seed")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    e = cli_util.add_command(sub, "eval", cmd_eval, "KL to the labels and how often the peak lands on a labelled robot")
    e.add_argument("--model", required=True, help="attention.onnx")
    e.add_argument("--labels", required=True, help="directory with labels.npz")
    e.add_argument("--use", default="graph", choices=["graph", "truth"], help="labels to compare with")
    x = cli_util.add_command(sub, "export", cmd_export, "export RUN/attention.pt to RUN/attention.onnx")
    x.add_argument("--run", required=True, help="run directory")
    return p


def main(argv=None) -> int:
    return cli_util.run(build_parser(), argv)
