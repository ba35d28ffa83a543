"""`cbc demo`: the whole collective-behavioural-cloning pipeline on the embedded default.

Stages (each prints its progress and time; each can be rerun alone with the command it
prints, from its inputs; a stage whose inputs are unchanged reuses its cached output):
  1. expert bag      cbc sim record (two_groups, frames at 5 Hz)
  2. graph           cbc sim dataset (flocking) + cbc gvae train, then cbc gvae infer on the bag;
                     graph F1 on the dataset's test split beside two baselines
  3. labels          cbc labels (GVAE graph and true graph)
  4. models          cbc detector train, cbc attention train (GVAE labels), cbc policy train
                     (two_groups expert data with the followers pushed off their motion,
                     --push-std, so that it shows the expert recovering from close neighbours;
                     GVAE selection)
  5. closed loop     cbc launch --mode cloned --lockstep --record (full perception chain)
  6. evaluation      oracle AE/TE/AMD of every selection (cbc bench policy), closed-loop metrics
  7. report          tables, plots, bags, per-node compute statistics, report.html
Everything goes to a new run folder results/demo_<time>/ (never overwritten); models are
cached in results/demo_cache/ by a hash of their inputs and settings.
"""

from __future__ import annotations

import hashlib
import html
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.results import machine_info, markdown_table

REPO = Path(os.environ.get("CBC_ROOT", Path(__file__).resolve().parents[4]))

# The embedded default, sized to finish in under 20 minutes on a 2-core CPU.  detector_epochs 10,
# not 5 (+90 s): at 5 the detector drew robots closer than 0.4 m at 0.63 of their width (range
# 1.6x too far, the closed-loop collision of one launch seed in five), at 10 at 0.88.
DEFAULT = {
    "seed": 0, "bag_duration_s": 60.0, "graph_sims": 1000, "gvae_epochs": 24, "detector_scenes": 1000,
    "detector_epochs": 10, "detector_eval_scenes": 300, "detector_calibration_scenes": 300, "attention_epochs": 15,
    "policy_sims": 40, "policy_epochs": 60,
    "policy_push_std_mps": 0.3,
    # The expert bag's followers (GVAE graph, attention labels) are pushed off their motion too.
    # Undisturbed, group I never spreads beyond 1.2 m, and the GVAE graph of the bag missed 14%
    # of the followers' true edges (recall 0.82 within 0.8 m, 0.89 at 0.8-1.2 m); the attention
    # net then never saw a leader 1.5 m away behind the other follower and, in the closed loop,
    # scored it 0.0-0.1 where the nearer follower had 1.0: the chain's in-loop recall was 0.925
    # (10 perception episodes x 20 s; 0.76 in the worst). Pushed at 0.3 m/s the bag's GVAE
    # graph has recall 0.997, precision 0.912 (false edges to the walkers), and the attention
    # trained on it gave in-loop recall 0.997 at precision 0.955, AE 0.065 against 0.073 (the
    # same 10 episodes; 2026-12-17, README). An earlier test with older models, one launch per
    # setting, had been inconclusive (AMD 1.11 -> 1.04 m with one attention training, 1.11 ->
    # 1.28 m with another).
    "bag_push_std_mps": 0.3,
    "closed_loop_s": 30.0, "eval_episodes": 5, "eval_duration_s": 30.0, "graph": "gvae",
    "posterior_fit": "exact",
}


# Every stage on the smallest inputs it takes (about 2 minutes here): for the test of the demo
# itself and for trying a change end to end; its figures mean nothing.
TINY = dict(DEFAULT, bag_duration_s=12.0, graph_sims=200, gvae_epochs=6, detector_scenes=60, detector_epochs=1,
            detector_eval_scenes=40, detector_calibration_scenes=40, attention_epochs=1, policy_sims=10,
            policy_epochs=2, closed_loop_s=4.0, eval_episodes=1, eval_duration_s=4.0)
BUDGETS = {"default": DEFAULT, "tiny": TINY}


def digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Path) and p.exists():
            files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
            for f in files:
                h.update(f.name.encode())
                h.update(hashlib.sha256(f.read_bytes()).digest())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:12]


class Pipeline:
    def __init__(self, out: Path, cache: Path, settings: dict) -> None:
        self.out, self.cache, self.s = out, cache, settings
        self.stages = []
        self.commands = []
        self.loop = None            # stage 5's closed-loop metrics (None: not run, --models-only)
        self.policy_table = None    # stage 6's bench policy figures (None: not run)

    def sh(self, args: list, log: str) -> None:
        """Run one cbc command (its output to a log file); stop the demo on failure."""
        self.commands.append("cbc " + " ".join(str(a) for a in args))
        path = self.out / "logs" / f"{log}.log"
        with open(path, "w") as fh:
            rc = subprocess.run(["cbc", *map(str, args)], stdout=fh, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            tail = "\n".join(path.read_text(errors="replace").splitlines()[-20:])
            raise RuntimeError(f"stage command failed (exit {rc}): cbc {' '.join(map(str, args))}\n{tail}\nlog: {path}")

    def stage(self, name: str, func) -> None:
        print(f"[demo] {name} ...", flush=True)
        t0 = time.monotonic()
        note = func() or ""
        secs = time.monotonic() - t0
        self.stages.append((name, secs, note))
        print(f"[demo] {name}: {secs:.0f} s {note}", flush=True)

    def cached(self, name: str, key: str, make) -> Path:
        """The cache folder of one model, made by make(tmp) unless it exists; the commands that
        made it are kept beside it and listed in the report either way (with their cache paths)."""
        path = self.cache / f"{name}_{key}"
        if not path.exists():
            tmp = path.with_name(path.name + ".partial")
            shutil.rmtree(tmp, ignore_errors=True)
            first = len(self.commands)
            make(tmp)
            made_by = [c.replace(str(tmp), str(path)) for c in self.commands[first:]]
            (tmp / "commands.json").write_text(json.dumps(made_by, indent=1))
            self.commands[first:] = made_by
            os.replace(tmp, path)
        elif (path / "commands.json").exists():
            self.commands += [f"{c}    # cached" for c in json.loads((path / "commands.json").read_text())]
        return path

    # --- stages ------------------------------------------------------------------------------
    def record(self):
        s = self.s
        self.bag = self.out / "bags" / "expert"
        self.sh(["sim", "record", "--scenario", "two_groups", "--duration", s["bag_duration_s"], "--frame-rate", 5,
                 "--seed", s["seed"] + 11, "--push-std", s["bag_push_std_mps"], "--out", self.bag, "--quiet"], "record")
        return f"-> {self.bag}"

    def graph(self):
        s = self.s
        key = digest("gvae", s["graph_sims"], s["gvae_epochs"], s["seed"], s["posterior_fit"],
                     REPO / "cbc_ws/src/cbc_policy/cbc_policy/gvae.py", REPO / "cbc_ws/src/cbc_policy/cbc_policy/pair_law.py")

        def make(tmp: Path):
            tmp.mkdir(parents=True)
            self.sh(["sim", "dataset", "--out", tmp / "data", "--sims", s["graph_sims"], "--seed", s["seed"],
                     "--workers", 2, "--quiet"], "gvae_dataset")
            self.sh(["gvae", "train", "--data", tmp / "data", "--out", tmp / "run", "--epochs", s["gvae_epochs"],
                     "--seed", s["seed"], "--posterior-fit", s["posterior_fit"]], "gvae_train")
        self.gvae_dir = self.cached("gvae", key, make)
        self.gvae = self.gvae_dir / "run" / "best.pt"
        self.graph_bag = self.out / "bags" / "graph"
        self.sh(["gvae", "infer", "--ckpt", self.gvae, "--bag", self.bag, "--out", self.graph_bag], "gvae_infer")
        self.graph_table = graph_table(self.gvae, self.gvae_dir / "data")
        return f"(model in {self.gvae_dir})"

    def labels(self):
        self.labels_dir = self.out / "labels"
        self.sh(["labels", "--bag", self.bag, "--graph", self.graph_bag, "--out", self.labels_dir, "--quiet"], "labels")

    def models(self):
        s = self.s
        dkey = digest("detector", s["detector_scenes"], s["detector_epochs"], s["seed"], s["detector_eval_scenes"],
                      s["detector_calibration_scenes"],
                      REPO / "cbc_ws/src/cbc_perception/cbc_perception/detector.py",
                      REPO / "cbc_ws/src/cbc_perception/cbc_perception/detector_cli.py")
        self.detector_dir = self.cached("detector", dkey, lambda tmp: self.sh(
            ["detector", "train", "--out", tmp, "--scenes", s["detector_scenes"], "--epochs", s["detector_epochs"],
             "--seed", s["seed"], "--eval-scenes", s["detector_eval_scenes"], "--calibration-scenes",
             s["detector_calibration_scenes"], "--quiet"], "detector_train"))
        akey = digest("attention", self.labels_dir / "labels.npz", s["attention_epochs"], s["seed"], s["graph"])
        self.attention_dir = self.cached("attention", akey, lambda tmp: self.sh(
            ["attention", "train", "--labels", self.labels_dir, "--out", tmp,
             "--use", "graph" if s["graph"] == "gvae" else "truth",
             "--epochs", s["attention_epochs"], "--seed", s["seed"], "--quiet"], "attention_train"))
        pkey = digest("policy", s["policy_sims"], s["policy_epochs"], s["policy_push_std_mps"], s["seed"], self.gvae,
                      s["graph"], *(REPO / "cbc_ws/src/cbc_policy/cbc_policy" / f for f in ("cloning.py", "selector.py")))

        def make_policy(tmp: Path):
            tmp.mkdir(parents=True)
            self.sh(["sim", "dataset", "--scenario", "two_groups", "--sims", s["policy_sims"], "--steps", 300,
                     "--stride", 1, "--seed", s["seed"] + 5, "--push-std", s["policy_push_std_mps"],
                     "--out", tmp / "data", "--workers", 2, "--quiet"], "policy_data")
            self.sh(["policy", "train", "--data", tmp / "data", "--selection", s["graph"], "--gvae", self.gvae,
                     "--out", tmp / "policy.npz", "--epochs", s["policy_epochs"]], "policy_train")
        self.policy_dir = self.cached("policy", pkey, make_policy)
        det = json.loads((self.detector_dir / "eval.json").read_text())
        width = det["calibration"]
        return (f"(detector mAP@0.5 {det['map50']:.3f}; box width / physical width, nominal look: "
                f"{width['before']['width_ratio_median']:.3f} -> {width['after']['width_ratio_median']:.3f} calibrated)")

    def closed_loop(self):
        s = self.s
        self.loop_bag = self.out / "bags" / "closed_loop"
        self.sh(["launch", "--robots", 5, "--scenario", "two_groups", "--mode", "cloned", "--lockstep",
                 "--duration", s["closed_loop_s"], "--record", self.loop_bag, "--run-dir", self.out / "launch",
                 # detections and selections both, so that a missed neighbour can be put on the
                 # detector or on the attention net
                 "--record-topics", "/swarm/*,/robot_*/odom,/robot_*/cmd_vel,/robot_*/neighbors,/robot_*/selected,"
                 "/robot_*/detections,/robot_*/node_stats",
                 "--detector", self.detector_dir / "detector.onnx", "--attention", self.attention_dir / "attention.onnx",
                 "--policy", self.policy_dir / "policy.npz", "--seed", s["seed"] + 3], "closed_loop")
        self.loop = closed_loop_metrics(self.loop_bag)
        return f"(AMD {self.loop['amd_m']:.2f} m, min distance {self.loop['min_distance_m']:.2f} m)"

    def evaluate(self):
        s = self.s
        self.sh(["bench", "policy", "--data", self.policy_dir / "data", "--gvae", self.gvae, "--epochs", s["policy_epochs"],
                 "--episodes", s["eval_episodes"], "--duration", s["eval_duration_s"], "--results", self.out], "policy_eval")
        self.policy_table = json.loads((self.out / "bench_policy" / "bench_policy.json").read_text())

    def report(self):
        write_report(self)


def graph_table(ckpt: Path, data: Path) -> list:
    from cbc_sim.dataset import load_dataset

    from .baselines import distance_scores, velocity_correlation_scores
    from .edge_metric import best_threshold, count_edges
    from .graph_training import model_from_checkpoint, predict_edges
    d = load_dataset(data)
    model, _ = model_from_checkpoint(ckpt)
    rows = []
    c = count_edges(predict_edges(model, d["test"]) > 0.5, d["test"].adj, d["test"].mask)
    rows.append(["GVAE (ours, demo budget)", c.precision, c.recall, c.f1])
    for name, fn in (("velocity correlation", lambda t: velocity_correlation_scores(t.vel, t.mask)),
                     ("distance oracle (range upper bound)", lambda t: distance_scores(t.pos, t.mask))):
        th = best_threshold(fn(d["val"]), d["val"].adj, d["val"].mask)
        c = count_edges(fn(d["test"]) > th, d["test"].adj, d["test"].mask)
        rows.append([name, c.precision, c.recall, c.f1])
    allp = count_edges(np.ones_like(d["test"].adj), d["test"].adj, d["test"].mask)
    rows.append(["all positive", allp.precision, allp.recall, allp.f1])
    return rows


def closed_loop_metrics(bag: Path) -> dict:
    from cbc_sim.bag import open_bag
    from .evaluation import COLLISION_M, group_one_mask, spacing
    from .perception_eval import ground_truth_series, truth_by_stamp
    truth_at = truth_by_stamp(bag)
    truth = ground_truth_series(bag, truth_at, need_graph=False)
    pos, group = truth["pos"], truth["group"]
    estimation = neighbour_errors(bag, truth_at)
    stats = {}
    reader = open_bag(bag)
    conns = [c for c in reader.connections if c.topic.endswith("/node_stats")]
    for conn, _, raw in (reader.messages(connections=conns) if conns else []):   # [] would mean every topic
        msg = reader.deserialize(raw, conn.msgtype)
        stats[msg.node_name] = (msg.compute_median_ms, msg.compute_p95_ms, msg.cpu_share, msg.count)
    reader.close()
    run = spacing(pos, group_one_mask(group))
    closest = float(run.closest_m.min())
    return {"amd_m": float(run.group_mean_m.mean()), "min_distance_m": closest,
            "max_group_spread_m": float(run.group_max_m.max()), "collision": closest < COLLISION_M,
            "diverged": run.diverged, "group_distance": run.group_mean_m.tolist(), "node_stats": stats,
            "estimation": estimation}


def neighbour_errors(bag: Path, truth_at: dict, range_m: float = 3.0) -> dict:
    """Position error (m) of every estimated neighbour against the nearest true robot, in the
    observer's body frame at the estimate's stamp: the PLKF fed by the real detector and
    attention (a wrongly selected robot still counts as matched to the robot it tracks)."""
    from .perception_eval import neighbour_views
    errors = []
    for msg, rel, _ in neighbour_views(bag, truth_at):
        for n in msg.neighbors:
            d = np.linalg.norm(rel - np.array([n.position.x, n.position.y]), axis=1)
            if np.linalg.norm(rel[np.argmin(d)]) <= range_m:
                errors.append(float(d.min()))
    e = np.array(errors)
    return {"neighbours": int(len(e)), "pos_error_mean_m": float(e.mean()) if len(e) else float("nan"),
            "pos_error_std_m": float(e.std()) if len(e) else float("nan"),
            "pos_error_median_m": float(np.median(e)) if len(e) else float("nan")}


def write_report(p: Pipeline) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = p.out
    slowest = max(p.stages, key=lambda s: s[1])
    stage_rows = [[n, f"{s:.0f}", note] for n, s, note in p.stages]
    sections = [
        ("Stages", ["stage", "seconds", "note"], stage_rows),
        ("Graph inference (flocking test split)", ["method", "precision", "recall", "F1"], p.graph_table),
    ]
    pol = None if p.policy_table is None else p.policy_table["figures"]["summary"]
    if pol is not None:
        sections.append(("Cloned policies in closed loop (oracle neighbours)",
                         ["selection", "AE", "TE (m)", "AMD (m)", "episodes with collision", "diverged"],
                         [[k, f"{v['AE'][0]:.4f}", f"{v['TE_m'][0]:.2f}", f"{v['AMD_m'][0]:.2f}",
                           v["episodes_with_collision"], v["diverged"]] for k, v in pol.items()]))
    loop = p.loop
    if loop is not None:
        t = np.arange(len(loop["group_distance"])) / 30.0
        fig, ax = plt.subplots(figsize=(7, 3))
        ax.plot(t, loop["group_distance"], label="cloned swarm, full perception chain")
        ax.axhline(0.8, color="g", ls="--", label="desired 0.8 m")
        ax.axhline(0.3, color="r", ls=":", label="collision 0.3 m")
        ax.axhline(3.0, color="k", ls=":", label="divergence 3 m")
        ax.set_xlabel("sim time (s)")
        ax.set_ylabel("group I mean mutual distance (m)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "closed_loop_distance.png", dpi=110)
        plt.close(fig)
        stats_rows = [[n, f"{v[0]:.2f}", f"{v[1]:.2f}", f"{v[2]:.2f}", v[3]] for n, v in sorted(loop["node_stats"].items())]
        sections += [
            ("Cloned swarm with the full perception chain (two_groups, lockstep)",
             ["AMD (m)", "min distance (m)", "max group-I spread (m)", "collision", "diverged"],
             [[f"{loop['amd_m']:.2f}", f"{loop['min_distance_m']:.2f}", f"{loop['max_group_spread_m']:.2f}",
               loop["collision"], loop["diverged"]]]),
            ("Neighbour estimation in the loop (real detector + attention + PLKF, within 3 m, planar)",
             ["estimates", "position error mean (m)", "std (m)", "median (m)"],
             [[loop["estimation"]["neighbours"], f"{loop['estimation']['pos_error_mean_m']:.3f}",
               f"{loop['estimation']['pos_error_std_m']:.3f}", f"{loop['estimation']['pos_error_median_m']:.3f}"]]),
            ("Per-node compute (closed loop)", ["node", "median ms", "p95 ms", "CPU share", "callbacks"], stats_rows),
        ]
    info = machine_info()
    md = ["# CBC demo report", "", f"Machine: {info['cpu']}, {info['cores']} cores; commit {info['git_commit']}; {info['date']}.",
          f"Total {sum(s[1] for s in p.stages):.0f} s; slowest stage: {slowest[0]} ({slowest[1]:.0f} s).", ""]
    body = [f"<h1>CBC demo report</h1><p>{html.escape(md[2])}<br>{html.escape(md[3])}</p>"]
    for head, cols, rows in sections:
        table = markdown_table(cols, rows)
        md += [f"## {head}", "", table, ""]
        body.append(f"<h2>{html.escape(head)}</h2><table border=1 cellpadding=3><tr>" +
                    "".join(f"<th>{html.escape(str(c))}</th>" for c in cols) + "</tr>" +
                    "".join("<tr>" + "".join(f"<td>{html.escape(f'{c:.3f}' if isinstance(c, float) else str(c))}</td>"
                                             for c in r) + "</tr>" for r in rows) + "</table>")
    for png in ("closed_loop_distance.png", "bench_policy/group_distance_episode0.png",
                "bench_policy/distance_distributions.png"):
        if (out / png).exists():
            md.append(f"![{png}]({png})")
            body.append(f"<p><img src='{png}' style='max-width:800px'></p>")
    md += ["## Commands", ""] + [f"    {c}" for c in p.commands]
    body.append("<h2>Commands</h2><pre>" + html.escape("\n".join(p.commands)) + "</pre>")
    body.append(f"<p>Bags: {html.escape(str(out / 'bags'))}</p>")
    (out / "report.md").write_text("\n".join(md) + "\n")
    (out / "report.html").write_text("<html><body style='font-family:sans-serif'>" + "\n".join(body) + "</body></html>\n")
    (out / "report.json").write_text(json.dumps({"stages": p.stages, "graph": p.graph_table, "policies": pol,
                                                 "closed_loop": None if loop is None else
                                                 {k: v for k, v in loop.items() if k != "group_distance"}},
                                                indent=1, default=str))


def run(args) -> int:
    settings = dict(BUDGETS[args.budget], seed=args.seed, graph=args.graph, posterior_fit=args.posterior_fit)
    base = Path(args.results) if args.results else REPO / "results"
    out = base / f"demo_{time.strftime('%Y%m%d_%H%M%S')}"
    k = 0
    while out.exists():
        k += 1
        out = base / f"demo_{time.strftime('%Y%m%d_%H%M%S')}_{k}"
    (out / "logs").mkdir(parents=True)
    (out / "bags").mkdir()
    cache = base / "demo_cache"
    cache.mkdir(parents=True, exist_ok=True)
    p = Pipeline(out, cache, settings)
    t0 = time.monotonic()
    try:
        stages = [("1 record expert bag", p.record), ("2 infer the graph (GVAE)", p.graph),
                  ("3 attention labels", p.labels), ("4 train detector, attention, policy", p.models),
                  ("5 cloned swarm, full perception chain", p.closed_loop),
                  ("6 closed-loop evaluation of every selection", p.evaluate), ("7 report", p.report)]
        if args.models_only:
            stages = stages[:4] + stages[-1:]
        for name, func in stages:
            p.stage(name, func)
    except RuntimeError as exc:
        sys.stderr.write(f"cbc demo: {exc}\n")
        return 1
    print(f"\ncbc demo done in {time.monotonic() - t0:.0f} s; report: {out / 'report.html'}")
    return 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc demo", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--seed", type=int, default=0, help="seed of every stage")
    p.add_argument("--results", default=None, help="results root (default ./results)")
    p.add_argument("--budget", default="default", choices=sorted(BUDGETS),
                   help="default: the embedded default (under 20 minutes); tiny: every stage on the smallest "
                        "inputs it takes (about 2 minutes, figures meaningless), to check the pipeline runs")
    p.add_argument("--models-only", dest="models_only", action="store_true",
                   help="stages 1-4 and the report: every model trained, or found in the cache, and no swarm run "
                        "(stages 5 and 6), e.g. to fill the model cache before a timed run")
    p.add_argument("--graph", default="gvae", choices=["gvae", "truth"],
                   help="interaction graph the attention labels and the policy imitate: the GVAE's (CBC) or, "
                        "for comparison, the simulator's true graph")
    p.add_argument("--posterior-fit", dest="posterior_fit", default="exact", choices=["elbo", "exact"],
                   help="how the GVAE is trained (cbc gvae train --posterior-fit): exact (the default), a "
                        "pair-law decoder fitted without labels and the posterior fitted to its exact posterior; "
                        "elbo, the paper's scheme, which on this data learns every edge on (graph F1 0.49)")
    return cli_util.run(p, argv)
