"""`cbc policy ...`: behavioural cloning and its closed-loop evaluation.

  cbc policy train --data DATA --selection gvae|range|knn|vision|truth --out POLICY.npz
  cbc policy eval  --policy SEL=POLICY.npz [--policy ...] --scenario two_groups --episodes 10
  cbc policy eval  --mode perception --policy SEL=POLICY.npz [--attention SEL=ATT.onnx] --episodes 3
  cbc bench policy --data DATA [--gvae RUN]   (train every selection, then evaluate them)
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.errors import ConfigError
from cbc_sim.results import results_dir, write_results

from .cloning import SELECTIONS, cloning_samples, fit_selector, load_episodes, selection_graph, train_policy
from .evaluation import (COLLISION_M, DESIRED_M, DIVERGENCE_M, FLOCKING_START_AREA_M, evaluate, evaluation_world,
                         paired_comparison)
from .policy import PolicyConfig, load_policy

LABELS = {"gvae": "ours (GVAE graph)", "range": "range-based (1.6 m)", "knn": "K-nearest (K = 2)",
          "vision": "vision-only", "truth": "true graph (reference)"}


def train_one(data: Path, selection: str, out: Path, gvae: Path | None, config: PolicyConfig,
              progress: bool = True) -> dict:
    ep = load_episodes(data)
    graph = selection_graph(ep, selection, gvae)
    samples = cloning_samples(ep, graph, config.n_max)
    meta = {"selection": selection, "data": str(data), "gvae": str(gvae) if gvae else None,
            "command": cli_util.command_line("cbc policy")}
    extra = None
    if selection == "gvae":
        # oracle-mode evaluation selects with this, not with the GVAE run on the clone's own motion
        selector, figures = fit_selector(ep, graph)
        extra, meta = selector.arrays(), {**meta, **figures}
    return train_policy(samples, config, out, meta, progress, extra)


def cmd_train(args) -> int:
    config = PolicyConfig(n_max=args.n_max, epochs=args.epochs, seed=args.seed)
    meta = train_one(Path(args.data), args.selection, Path(args.out), Path(args.gvae) if args.gvae else None, config)
    print(f"policy ({args.selection}) -> {args.out}: held-out action error {meta['val_action_error']:.4f} "
          f"(zero action {meta['val_zero_action_error']:.4f}) on {meta['val_samples']} samples of "
          f"{meta['val_split']} ({meta['samples']} in all)")
    return 0


def evaluate_policies(policies: dict, scenario: str, episodes: int, duration_s: float, seed: int,
                      gvae: Path | None, results: Path | None, name: str = "policy_eval",
                      budget: dict | None = None, mode: str = "oracle", models: dict | None = None,
                      robots: int = 5, flocking_area_m: float = FLOCKING_START_AREA_M) -> dict:
    """Closed-loop episodes of every policy; mode oracle (in-process, true neighbour states) or
    perception (the nodes through `cbc launch`, cbc_policy.perception_eval; `models` gives per
    selection the launch's --detector / --attention overrides), in cbc_policy.evaluation.evaluation_world."""
    sim = evaluation_world(scenario, robots, flocking_area_m)
    out = results_dir(name, results)
    summary, metrics = {}, {}
    for selection, path in policies.items():
        policy = load_policy(path)             # a broken policy stops the run before any episode
        t0 = time.monotonic()
        if mode == "perception":
            from .perception_eval import evaluate_perception
            m = evaluate_perception(path, selection, sim, episodes, duration_s, seed, out / "episodes",
                                    (models or {}).get(selection))
        else:
            m = evaluate(policy, selection, sim, episodes, duration_s, seed, gvae)
        metrics[selection] = m
        summary[selection] = {
            "AE": [float(m.ae.mean()), float(m.ae.std())], "TE_m": [float(m.te.mean()), float(m.te.std())],
            "AMD_m": [float(m.amd.mean()), float(m.amd.std())], "collision_steps": float(m.collisions.sum()),
            "episodes_with_collision": int((m.collisions > 0).sum()), "diverged": int(m.diverged.sum()),
            "episodes_with_collision_group_one": int((m.collisions_group_one > 0).sum()),
            "expert_episodes_with_collision": int((m.expert_collisions > 0).sum()),
            "expert_AMD_m": [float(m.expert_amd.mean()), float(m.expert_amd.std())],
            "expert_diverged": int(m.expert_diverged.sum()),
            "min_distance_m": float(m.min_distance.min()), "seconds": time.monotonic() - t0, "policy": str(path),
            "per_episode": {"AE": m.ae.tolist(), "TE_m": m.te.tolist(), "AMD_m": m.amd.tolist()}}
        if m.selection is not None:
            from .perception_eval import selection_figures
            pooled = {k: sum(c[k] for c in m.selection) for k in m.selection[0]}
            summary[selection]["selection_in_loop"] = selection_figures(pooled)
        print(f"{LABELS.get(selection, selection)}: AE {m.ae.mean():.4f} TE {m.te.mean():.3f} m "
              f"AMD {m.amd.mean():.3f} m, collisions {int(m.collisions.sum())}, diverged {int(m.diverged.sum())}",
              flush=True)
    plot_distances(out, metrics, sim.dt_s)
    rows = []
    for sel, s in summary.items():
        rows.append([LABELS.get(sel, sel), f"{s['AE'][0]:.4f} +- {s['AE'][1]:.4f}", f"{s['TE_m'][0]:.2f} +- {s['TE_m'][1]:.2f}",
                     f"{s['AMD_m'][0]:.2f} +- {s['AMD_m'][1]:.2f}", s["episodes_with_collision"],
                     s["episodes_with_collision_group_one"], s["diverged"], f"{s['min_distance_m']:.2f}"])
    expert = next(iter(summary.values())) if summary else None
    how = ("oracle mode (neighbours selected online on true states with each policy's own method)" if mode == "oracle"
           else f"perception mode ({robots} robots; every episode a lockstep run of the nodes, `cbc launch --mode cloned "
                "--lockstep --selection SEL`: camera frames -> stitcher -> detector -> attention -> PLKF -> controller, "
                "the selection made by the chain: attention net for ours and the true graph, every detection for "
                "vision-only, the range / K-nearest rule on the PLKF estimates; bags and launch logs under episodes/)")
    world = (f" ({robots} robots, the {' / '.join(sim.scenario.rules)} rule, started in a {flocking_area_m:g}-m square)"
             if scenario == "flocking" else "")
    notes = (f"{episodes} seeded episodes x {duration_s:.0f} s of {scenario}{world}, {how}. Collision: two robots closer than {COLLISION_M} m; "
             f"divergence: two group-I robots farther apart than {DIVERGENCE_M} m; desired spacing {DESIRED_M} m. "
             + (f"The expert swarm itself, from the same starts, has a collision (any two robots) in "
                f"{expert['expert_episodes_with_collision']} of {episodes} episodes, group I's AMD "
                f"{expert['expert_AMD_m'][0]:.2f} +- {expert['expert_AMD_m'][1]:.2f} m, and diverges in "
                f"{expert['expert_diverged']} of {episodes}. " if expert else "") +
             "Paper (Table II): ours AE 0.028, TE 0.95 m, AMD 0.85 m; hand-made selections AE 0.051-0.092, "
             "TE 1.79-3.01 m, AMD 0.95-2.01 m.")
    if budget:
        notes += " " + " ".join(f"{k}: {v}." for k, v in budget.items())
    if mode == "perception":
        notes += " Models (else the committed cpu-profile defaults of `cbc launch`): " + "; ".join(
            f"{sel}: policy {policies[sel]}" + "".join(f", {k} {v}" for k, v in (models or {}).get(sel, {}).items())
            for sel in policies) + "."
    tables = [("Closed loop, mean +- std over episodes", ["selection", "AE", "TE (m)", "AMD (m)",
                                                         "episodes with collision", "of them inside group I",
                                                         "diverged", "min distance (m)"], rows)]
    paired = {sel: paired_comparison(metrics["gvae"], m) for sel, m in metrics.items()
              if "gvae" in metrics and sel != "gvae"}
    if paired:
        cell = lambda f, digits: (f"{f['other_minus_ours']:+.{digits}f} +- {f['stderr']:.{digits}f}, "
                                  f"{f['ours_lower']} of {f['episodes']}")
        tables.append(("Ours against each selection, episode by episode (the same starts): the other's figure minus "
                       "ours, mean +- standard error (positive: ours lower), and in how many episodes ours is lower",
                       ["selection", "AE", "TE (m)", f"AMD's distance from {DESIRED_M} m (m)"],
                       [[LABELS.get(sel, sel), cell(f["AE"], 4), cell(f["TE_m"], 2), cell(f["AMD_error_m"], 2)]
                        for sel, f in paired.items()]))
    chain = {sel: s["selection_in_loop"] for sel, s in summary.items() if "selection_in_loop" in s}
    if chain:
        tables.append(("The chain's selection in the loop (cbc_policy.perception_eval.selection_counts: what each "
                       "follower's policy acted on, against the true graph, pooled over its neighbors messages)",
                       ["selection", "precision", "recall", "follower messages", "true neighbours acted on",
                        "wrong robots", "phantoms", "true neighbours missed"],
                       [[LABELS.get(sel, sel), f"{c['precision']:.3f}", f"{c['recall']:.3f}", c["messages"],
                         c["true_positive"], c["wrong_robot"], c["phantom"], c["missed"]] for sel, c in chain.items()]))
    write_results(name, f"cbc policy eval ({scenario}, {mode}): cloned swarm against the expert",
                  tables, {"summary": summary, "paired_with_gvae": paired, "scenario": scenario, "episodes": episodes,
                           "duration_s": duration_s,
                           **({"start_area_m": flocking_area_m} if scenario == "flocking" else {})},
                  results, notes)
    return summary


def plot_distances(out: Path, metrics: dict, dt: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for sel, m in metrics.items():
        t = np.arange(m.group_distance.shape[1]) * dt
        ax.plot(t, m.group_distance[0], label=LABELS.get(sel, sel), lw=1.2)
    ax.axhline(DESIRED_M, color="g", ls="--", label=f"desired {DESIRED_M} m")
    ax.axhline(COLLISION_M, color="r", ls=":", label=f"collision {COLLISION_M} m")
    ax.axhline(DIVERGENCE_M, color="k", ls=":", label=f"divergence {DIVERGENCE_M} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("group I mean mutual distance (m)")
    ax.set_title("episode 0")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "group_distance_episode0.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    data = [m.group_distance.reshape(-1) for m in metrics.values()]
    ax.violinplot(data, showmedians=True)
    ax.set_xticks(range(1, len(data) + 1), [LABELS.get(s, s).split(" (")[0] for s in metrics], fontsize=8)
    ax.axhline(DESIRED_M, color="g", ls="--")
    ax.set_ylabel("group I mean mutual distance (m)")
    fig.tight_layout()
    fig.savefig(out / "distance_distributions.png", dpi=110)
    plt.close(fig)


def parse_policies(items: list, flag: str = "--policy") -> dict:
    """{selection: path} from SELECTION=PATH arguments."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(flag, item, "SELECTION=PATH, e.g. gvae=results/policies/gvae.npz")
        sel, path = item.split("=", 1)
        if sel not in SELECTIONS:
            raise ConfigError(flag, sel, "a selection from " + ", ".join(SELECTIONS))
        out[sel] = Path(path)
    return out


def perception_models(args, selections) -> dict:
    """Per selection the launch's model overrides: --detector for all, --attention SEL=PATH."""
    attention = parse_policies(args.attention, "--attention") if args.attention else {}
    if "gvae" in selections and "gvae" not in attention:
        raise ConfigError("--attention", None, "gvae=ATTENTION.onnx: an attention net trained on the GVAE's labels "
                          "(cbc attention train --use graph), which selects online for the gvae policy")
    if args.scenario != "two_groups" and "truth" in selections and "truth" not in attention:
        # the committed net imitates two_groups' true graph (its groups), not a flocking rule
        raise ConfigError("--attention", None, f"truth=ATTENTION.onnx: an attention net trained on {args.scenario} "
                          "labels of the true graph (cbc attention train --use truth); the committed "
                          "models/attention_cpu.onnx imitates two_groups' groups")
    models = {}
    for sel in selections:
        models[sel] = {"detector": Path(args.detector)} if args.detector else {}
        if sel in attention:
            models[sel]["attention"] = attention[sel]
        for key, path in models[sel].items():
            if not path.is_file():
                raise ConfigError(f"--{key}", str(path), "an existing .onnx file")
        if args.params:
            models[sel]["params"] = list(args.params)
    if args.params:
        from .launcher import extra_params_files
        extra_params_files(args.params)          # refused here, before the first episode
    return models


def check_mode(args) -> None:
    if args.mode not in ("oracle", "perception"):
        raise ConfigError("--mode", args.mode, "oracle or perception")
    if args.params and args.mode != "perception":
        raise ConfigError("--params", args.params, "--mode perception (oracle mode runs no nodes)")
    if args.mode == "perception" and not 3 <= args.robots <= 5:
        raise ConfigError("--robots", args.robots, "3-5 in perception mode (two_groups: group I of 3 + 0-2 walkers; "
                          "flocking: a leader and 2-4 followers, each running the five nodes)")


def check_world(args) -> None:
    """Draw the evaluation's starts as cbc_policy.evaluation.evaluate will (the same episodes and
    seed), so that a start square too small for its robots is refused before any training or
    episode, not after them."""
    from cbc_sim.scenarios import make_swarm
    try:
        robots = getattr(args, "robots", 5)
        make_swarm(evaluation_world(args.scenario, robots, args.area), args.episodes, np.random.default_rng(args.seed))
    except ConfigError as err:
        options = {"area_m": ("--area", args.area), "robots": ("--robots", robots)}   # world field: option
        if err.parameter not in options:
            raise
        raise ConfigError(*options[err.parameter], err.expected) from None


def cmd_eval(args) -> int:
    check_mode(args)
    check_world(args)
    policies = parse_policies(args.policy)
    # a gvae policy carries the selector fitted to its GVAE graph; only older ones run the GVAE online
    if args.mode == "oracle" and "gvae" in policies and not args.gvae and load_policy(policies["gvae"]).selector is None:
        raise ConfigError("--gvae", None, f"the GVAE checkpoint that selects neighbours online for {policies['gvae']}, "
                          "a gvae policy without a selector of its own")
    models = perception_models(args, policies) if args.mode == "perception" else None
    evaluate_policies(policies, args.scenario, args.episodes, args.duration, args.seed,
                      Path(args.gvae) if args.gvae else None, args.results,
                      name="policy_eval" if args.mode == "oracle" else "policy_eval_perception",
                      mode=args.mode, models=models, robots=args.robots, flocking_area_m=args.area)
    return 0


def bench(args) -> int:
    selections = [s for s in args.selections.split(",") if s]
    if "gvae" in selections and not args.gvae:
        raise ConfigError("--gvae", None, "a GVAE checkpoint for the gvae selection (or drop it from --selections)")
    check_world(args)
    out = results_dir("bench_policy", args.results) / "policies"
    out.mkdir(parents=True, exist_ok=True)
    config = PolicyConfig(epochs=args.epochs, seed=args.seed)
    policies, budget = {}, {}
    for sel in selections:
        meta = train_one(Path(args.data), sel, out / f"{sel}.npz", Path(args.gvae) if args.gvae else None, config)
        policies[sel] = out / f"{sel}.npz"
        budget[f"{sel} training"] = (f"{meta['samples'] - meta['val_samples']} training samples x {config.epochs} "
                                     f"epochs, {meta['seconds']:.0f} s, held-out AE {meta['val_action_error']:.4f} "
                                     f"(zero action {meta['val_zero_action_error']:.4f}) on {meta['val_split']}")
    evaluate_policies(policies, args.scenario, args.episodes, args.duration, args.seed,
                      Path(args.gvae) if args.gvae else None, args.results, name="bench_policy", budget=budget,
                      flocking_area_m=args.area)
    return 0


def build_parser():
    p = cli_util.parser("cbc policy", __doc__)
    sub = cli_util.subparsers(p)
    t = cli_util.add_command(sub, "train", cmd_train, "clone the expert from the neighbours a selection picks")
    t.add_argument("--data", required=True, help="dataset directory (train split) or an expert bag")
    t.add_argument("--selection", required=True, choices=SELECTIONS, help="neighbour selection")
    t.add_argument("--gvae", default=None, help="GVAE run/checkpoint (for --selection gvae)")
    t.add_argument("--out", required=True, help="policy file to write (.npz)")
    t.add_argument("--n-max", dest="n_max", type=int, default=4, help="neighbour slots of the MLP input")
    t.add_argument("--epochs", type=int, default=30, help="training epochs")
    t.add_argument("--seed", type=int, default=0, help="training seed")
    e = cli_util.add_command(sub, "eval", cmd_eval, "closed-loop episodes: AE, TE, AMD, collisions, divergence")
    e.add_argument("--policy", action="append", required=True, help="SELECTION=POLICY.npz (repeat)")
    e.add_argument("--mode", default="oracle", help="oracle (true neighbour states, in-process) | perception "
                   "(every episode a lockstep run of the nodes: cameras -> detector -> attention -> PLKF -> controller)")
    e.add_argument("--gvae", default=None, help="oracle mode: GVAE checkpoint that selects online for a gvae policy "
                   "without a selector of its own (policies trained before the selector)")
    e.add_argument("--attention", action="append", default=[],
                   help="perception mode: SELECTION=ATTENTION.onnx (repeat; gvae needs one trained on the GVAE's "
                        "labels; truth's default models/attention_cpu.onnx, trained on two_groups' true graph: "
                        "flocking needs its own)")
    e.add_argument("--detector", default=None, help="perception mode: detector.onnx (default models/detector_cpu.onnx)")
    e.add_argument("--robots", type=int, default=5, help="robots in the evaluation's world (two_groups: 3-5; "
                   "perception mode: 3-5)")
    e.add_argument("--params", action="append", default=[], metavar="NODE=FILE",
                   help="perception mode: cbc launch --params for every episode (one more parameters file for a "
                        "node, e.g. estimator=results/noise_fit/estimator_bias_considered.yaml); repeat")
    e.add_argument("--scenario", default="two_groups", choices=["two_groups", "flocking"], help="scenario")
    add_area_option(e)
    e.add_argument("--episodes", type=int, default=10, help="seeded episodes")
    e.add_argument("--duration", type=float, default=60.0, help="episode length, s")
    e.add_argument("--seed", type=int, default=100, help="first episode seed")
    e.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return p


def add_area_option(p) -> None:
    p.add_argument("--area", type=float, default=FLOCKING_START_AREA_M,
                   help="flocking: side of the square the robots start in, m (the default keeps the expert together: "
                        "cbc_policy.evaluation.FLOCKING_START_AREA_M)")


def main(argv=None) -> int:
    return cli_util.run(build_parser(), argv)


def bench_main(argv=None) -> int:
    p = cli_util.parser("cbc bench policy", "Train a policy for every selection on the same data, then evaluate "
                        "them closed loop (Table II).")
    p.set_defaults(func=bench)
    p.add_argument("--data", required=True, help="dataset directory (two_groups expert data) or expert bag")
    p.add_argument("--gvae", default=None, help="GVAE checkpoint for the gvae selection")
    p.add_argument("--selections", default=",".join(SELECTIONS), help="comma-separated selections")
    p.add_argument("--epochs", type=int, default=30, help="policy training epochs")
    p.add_argument("--scenario", default="two_groups", choices=["two_groups", "flocking"], help="scenario")
    add_area_option(p)
    p.add_argument("--episodes", type=int, default=10, help="seeded episodes")
    p.add_argument("--duration", type=float, default=60.0, help="episode length, s")
    p.add_argument("--seed", type=int, default=100, help="first episode seed")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
