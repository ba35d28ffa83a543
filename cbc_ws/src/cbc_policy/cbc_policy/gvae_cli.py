"""`cbc gvae ...`: train, evaluate and apply the GVAE interaction-graph model."""

from __future__ import annotations

import json
import os
from pathlib import Path

from cbc_sim import cli_util
from cbc_sim.errors import InputError

MIN_STEPS = 8


def check_against_checkpoint(traj, ck: dict) -> None:
    max_agents = ck.get("meta", {}).get("max_agents")
    n = int(traj.mask.sum(1).max())
    if max_agents is not None and n > max_agents:
        raise InputError(traj.path, "pos", f"{n} agents, more than the checkpoint was trained for ({max_agents})")


def cmd_train(args) -> int:
    import torch

    from cbc_sim.dataset import load_dataset

    from .graph_training import build_model, data_fingerprint, train, world_and_rank
    from .gvae import GVAEConfig
    data = load_dataset(args.data, splits=("train", "val"), min_steps=MIN_STEPS)
    config = GVAEConfig.preset(args.preset)
    for key in ("epochs", "seed", "batch_size", "lr", "posterior_fit"):
        if getattr(args, key) is not None:
            setattr(config, key, getattr(args, key))
    torch.manual_seed(config.seed)
    # under torchrun the processes on one machine share its cores
    local_ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // local_ranks))
    model = build_model("gvae", config.to_dict())
    meta = {"max_agents": int(data["train"].n_agents), "dt_s": data["train"].dt, "data": str(args.data),
            "data_fingerprint": data_fingerprint(data["train"]), "preset": args.preset,
            "command": cli_util.command_line("cbc gvae")}
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    result = train(model, config, data["train"], data["val"], Path(args.out), device=device, resume=args.resume,
                   meta=meta)
    if world_and_rank()[1] != 0:                       # rank 0 validates and reports
        return 0
    last = result.history[-1] if result.history else {}
    print(f"trained {result.epochs_run} epochs in {result.seconds:.0f} s; last val F1 {last.get('val_f1', 0):.3f}; "
          f"checkpoints in {args.out}")
    return 0


def evaluate_checkpoint(ckpt: Path, data_dir: Path, split: str = "test") -> dict:
    from cbc_sim.dataset import load_split

    from .edge_metric import counts_by_agent_number, count_edges
    from .graph_training import model_from_checkpoint, predict_edges
    model, ck = model_from_checkpoint(ckpt)
    traj = load_split(Path(data_dir) / f"{split}.npz", min_steps=MIN_STEPS)
    check_against_checkpoint(traj, ck)
    prob = predict_edges(model, traj)
    pred = prob > 0.5
    out = {"method": ck["method"], "checkpoint": str(ck["path"]), "split": split, **count_edges(pred, traj.adj, traj.mask).as_dict()}
    out["by_agents"] = {n: c.as_dict() for n, c in counts_by_agent_number(pred, traj.adj, traj.mask).items()}
    return out


def cmd_eval(args) -> int:
    out = evaluate_checkpoint(Path(args.ckpt), Path(args.data), args.split)
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(f"{out['method']} on {args.data}/{args.split}: precision {out['precision']:.3f} recall "
              f"{out['recall']:.3f} F1 {out['f1']:.3f} (tp {out['tp']}, fp {out['fp']}, fn {out['fn']}, tn {out['tn']})")
    return 0


def cmd_infer(args) -> int:
    from .graph_inference import infer_bag
    path, n = infer_bag(Path(args.ckpt), Path(args.bag), Path(args.out), overwrite=args.overwrite,
                        threshold=args.threshold)
    print(f"wrote {n} InteractionGraph messages to {path}")
    return 0


def build_parser():
    p = cli_util.parser("cbc gvae", __doc__)
    sub = cli_util.subparsers(p)
    t = cli_util.add_command(sub, "train", cmd_train, "train the GVAE on DIR/{train,val}.npz")
    t.add_argument("--data", required=True, help="dataset directory (cbc sim dataset)")
    t.add_argument("--preset", default="cpu", choices=["cpu", "paper"], help="hyper-parameter preset")
    t.add_argument("--out", required=True, help="run directory for checkpoints (last.pt, best.pt) and history.json")
    t.add_argument("--epochs", type=int, default=None, help="override the preset's epochs")
    t.add_argument("--batch-size", dest="batch_size", type=int, default=None, help="override the batch size")
    t.add_argument("--lr", type=float, default=None, help="override the Adam learning rate")
    t.add_argument("--seed", type=int, default=None, help="training seed (default: the preset's, 0)")
    t.add_argument("--posterior-fit", dest="posterior_fit", default=None, choices=["elbo", "exact"],
                   help="elbo: the paper's training (default); exact: pair-law decoder fitted without labels, "
                        "posterior fitted to its exact posterior")
    t.add_argument("--resume", action="store_true", help="continue from RUN/last.pt")
    t.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available); torchrun for DDP")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: all cores, shared out among "
                   "torchrun's processes)")
    e = cli_util.add_command(sub, "eval", cmd_eval, "edge precision, recall and F1 on a split")
    e.add_argument("--ckpt", required=True, help="run directory or checkpoint file")
    e.add_argument("--data", required=True, help="dataset directory")
    e.add_argument("--split", default="test", choices=["train", "val", "test"], help="split to score")
    e.add_argument("--json", action="store_true", help="print one JSON object with the counts")
    i = cli_util.add_command(sub, "infer", cmd_infer, "infer the interaction graph of a recorded bag")
    i.add_argument("--ckpt", required=True, help="run directory or checkpoint file")
    i.add_argument("--bag", required=True, help="bag with /swarm/ground_truth (or robot_<i>/odom)")
    i.add_argument("--out", required=True, help="output bag with /swarm/inferred_graph (cbc_msgs/InteractionGraph)")
    i.add_argument("--threshold", type=float, default=0.5, help="probability above which an edge is set")
    i.add_argument("--overwrite", action="store_true", help="replace an existing output bag")
    return p


def main(argv=None) -> int:
    return cli_util.run(build_parser(), argv)
