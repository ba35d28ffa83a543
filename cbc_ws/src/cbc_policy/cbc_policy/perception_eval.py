"""Closed-loop evaluation with the full perception chain (`cbc policy eval --mode perception`).

Every episode is a real run of the nodes: `cbc launch --mode cloned --lockstep` (sim_node
with the world of cbc_policy.evaluation.evaluation_world and, per follower, stitcher ->
detector -> attention -> estimator -> controller), with the policy's own selection made
online by the chain (cbc_policy.launcher.selection_params:
the attention net for gvae and truth, every detection for vision, the range or K-nearest
rule on the PLKF estimates for range and knn), recorded to a bag.  The metrics come from
the bag's ground truth, with the definitions of oracle mode (cbc_policy.evaluation):

  AE   per follower step |applied command - expert command in the same state|: the
       expert's recomputed from the recorded positions, headings and true graph
       (cbc_sim.scenarios.follower_velocity, body_command), the applied one read from the
       next state (its velocity in the body frame of this step, and its yaw rate);
  TE   the followers' mean distance to an expert run of the same world (SimWorld with the
       episode's seed: the same start, leader path and random draws);
  AMD, collisions, divergence: group I's mean pairwise distance, closest pair, spread (in
       flocking, which has no groups, group I is the whole swarm: evaluation.group_one_mask);
  selection (selection_counts): what each follower's policy acted on, from its recorded
       neighbors and the controller's own SelectionRule, against the true graph.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbc_sim.errors import CbcError, InputError
from cbc_sim.kinematics import world_to_body
from cbc_sim.params import SimParams
from cbc_sim.scenarios import body_command, follower_velocity
from cbc_sim.sim_world import SimWorld

from .evaluation import COLLISION_M, EpisodeMetrics, group_one_mask, spacing
from .policy import SelectionRule

RECORD_TOPICS = "/swarm/ground_truth,/robot_*/neighbors"


def truth_by_stamp(bag: Path) -> dict:
    """{header stamp ns: swarm_state_arrays} of a bag's /swarm/ground_truth (one per sim step)."""
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import stamp_to_ns, swarm_state_arrays
    reader = open_bag(bag)
    try:
        return {stamp_to_ns(msg.header.stamp): swarm_state_arrays(msg)
                for _, _, msg in read_messages(reader, ["/swarm/ground_truth"])}
    finally:
        reader.close()


def ground_truth_series(bag: Path, rows: dict | None = None, need_graph: bool = True) -> dict:
    """Stacked ground truth of a bag (or of its `truth_by_stamp` rows), one row per sim step:
    stamp_ns [T], pos [T, N, 2], yaw [T, N], vel [T, N, 2], omega [T, N], adj [T, N, N], group [N].
    need_graph=False takes a bag whose truth holds no interaction graph (adj is then None)."""
    rows = truth_by_stamp(bag) if rows is None else rows
    if len(rows) < 2:
        raise InputError(bag, "/swarm/ground_truth", f"{len(rows)} ground-truth messages; a closed-loop run needs more")
    stamps = sorted(rows)
    first = rows[stamps[0]]
    has_graph = first["adj"] is not None
    if need_graph and not has_graph:
        raise InputError(bag, "/swarm/ground_truth", "no true interaction graph (needed for the expert's command)")
    def stacked(key: str) -> np.ndarray:
        return np.array([rows[t][key] for t in stamps])
    return {"stamp_ns": np.array(stamps), "group": first["group"], "adj": stacked("adj") if has_graph else None,
            **{k: stacked(k) for k in ("pos", "yaw", "vel", "omega")}}


def neighbour_views(bag: Path, truth_at: dict):
    """Every recorded `robot_<i>/neighbors` message beside the truth at its stamp.

    Yields (msg, rel, interacts): rel [N-1, 2] the other robots' true positions in the
    observer's body frame at the message's stamp (m), interacts [N-1] bool the true graph's
    row of the observer (None when the truth holds no graph).  Messages whose stamp has no
    ground-truth row are skipped."""
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import stamp_to_ns
    reader = open_bag(bag)
    try:
        topics = sorted({c.topic for c in reader.connections if c.topic.endswith("/neighbors")})
        for topic, _, msg in read_messages(reader, topics) if topics else []:
            truth = truth_at.get(stamp_to_ns(msg.header.stamp))
            if truth is None:
                continue
            i = int(np.nonzero(truth["ids"] == int(topic.split("/")[1].split("_")[1]))[0][0])
            others = np.delete(np.arange(len(truth["ids"])), i)
            rel = world_to_body(truth["pos"][others] - truth["pos"][i], truth["yaw"][i])
            interacts = None if truth["adj"] is None else truth["adj"][i, others].astype(bool)
            yield msg, rel, interacts
    finally:
        reader.close()


# An estimate farther than this from every robot tracks nothing (a phantom); 0.5 m is 6x the
# chain's median in-loop position error and under the closest robots' spacing.
MATCH_GATE_M = 0.5


def message_counts(est: np.ndarray, age_s: np.ndarray, rel: np.ndarray, interacts: np.ndarray,
                   rule: SelectionRule, gate_m: float = MATCH_GATE_M) -> np.ndarray:
    """[true positives, wrong robots, phantoms, misses] of one follower's estimates est [K, 2]
    (body frame, m; age_s [K] since their last measurement) against the other robots' true
    positions rel [M, 2] and its true graph row interacts [M] bool.  Each estimate the policy
    acts on (rule.kept) is matched to the nearest robot within gate_m: a true positive when
    that robot is a true neighbour, a wrong robot when not, a phantom when no robot is that
    near or the robot is already matched; a true neighbour without an estimate is a miss."""
    counts = np.zeros(4, int)
    matched = np.zeros(len(rel), bool)
    for k in rule.kept(np.asarray(est, float).reshape(-1, 2), np.asarray(age_s, float)):
        d = np.linalg.norm(rel - est[k], axis=1)
        j = int(np.argmin(d))
        if d[j] > gate_m or matched[j]:
            counts[2] += 1
        else:
            matched[j] = True
            counts[0 if interacts[j] else 1] += 1
    counts[3] = int((interacts & ~matched).sum())
    return counts


def selection_counts(bag: Path, truth_at: dict, rule: SelectionRule, gate_m: float = MATCH_GATE_M) -> dict:
    """The chain's selection in the loop against the true graph: message_counts pooled over
    every neighbors message of a follower (an observer with true neighbours) in a bag."""
    total, messages = np.zeros(4, int), 0
    for msg, rel, interacts in neighbour_views(bag, truth_at):
        if interacts is None or not interacts.any():
            continue            # leaders and walkers: nobody to select
        messages += 1
        est = np.array([[n.position.x, n.position.y] for n in msg.neighbors]).reshape(-1, 2)
        age = np.array([n.time_since_update_s for n in msg.neighbors], float)
        total += message_counts(est, age, rel, interacts, rule, gate_m)
    return {"messages": messages, **dict(zip(("true_positive", "wrong_robot", "phantom", "missed"), map(int, total)))}


def selection_figures(counts: dict) -> dict:
    """Precision and recall of pooled selection_counts (nan when undefined)."""
    kept = counts["true_positive"] + counts["wrong_robot"] + counts["phantom"]
    truth = counts["true_positive"] + counts["missed"]
    return {"precision": counts["true_positive"] / kept if kept else float("nan"),
            "recall": counts["true_positive"] / truth if truth else float("nan"), **counts}


def action_errors(gt: dict, follower: np.ndarray, sim: SimParams) -> np.ndarray:
    """[T-1, F] |applied - expert| (body-frame [vx, vy, omega]) of the followers at each step."""
    expert = body_command(follower_velocity(gt["pos"], gt["adj"].astype(bool), sim), gt["yaw"], sim)[:-1]
    applied = np.concatenate([world_to_body(gt["vel"][1:], gt["yaw"][:-1]), gt["omega"][1:, :, None]], -1)
    return np.linalg.norm(applied - expert, axis=-1)[:, follower]


def expert_run(sim: SimParams, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions [steps, N, 2] of the expert swarm of the same world, followers [N] bool)."""
    world = SimWorld(sim, seed)
    out = [world.swarm.pos[0].copy()]
    for _ in range(steps - 1):
        world.step()
        out.append(world.swarm.pos[0].copy())
    return np.array(out), world.followers()


def episode_metrics(bag: Path, sim: SimParams, seed: int, rule: SelectionRule | None = None) -> dict:
    """AE, TE, AMD, collision and divergence figures of one recorded closed-loop episode, and
    with `rule` the selection_counts of the chain's selection."""
    truth_at = truth_by_stamp(bag)
    gt = ground_truth_series(bag, truth_at)
    step = np.round(gt["stamp_ns"] / (sim.dt_s * 1e9)).astype(int)
    if (np.diff(step) != 1).any():
        raise InputError(bag, "/swarm/ground_truth", "not one message per sim step (a lost message or another dt)")
    expert, follower = expert_run(sim, seed, step[-1] + 1)
    if len(follower) != gt["pos"].shape[1]:
        raise InputError(bag, "/swarm/ground_truth", f"{gt['pos'].shape[1]} robots, the scenario has {len(follower)}")
    expert = expert[step]
    te = np.linalg.norm(gt["pos"] - expert, axis=-1)[:, follower]
    g1 = group_one_mask(gt["group"])
    run, run_expert = spacing(gt["pos"], g1), spacing(expert, g1)
    return {"ae": float(action_errors(gt, follower, sim).mean()), "te": float(te.mean()),
            "amd": float(run.group_mean_m.mean()), "collisions": int((run.closest_m < COLLISION_M).sum()),
            "collisions_group_one": int((run.group_min_m < COLLISION_M).sum()),
            "expert_collisions": int((run_expert.closest_m < COLLISION_M).sum()),
            "diverged": run.diverged, "group_distance": run.group_mean_m, "min_distance": run.closest_m,
            "expert_amd": float(run_expert.group_mean_m.mean()), "expert_diverged": run_expert.diverged,
            "selection": None if rule is None else selection_counts(bag, truth_at, rule)}


def chain_selection_rule(selection: str, policy_path: Path) -> SelectionRule:
    """The SelectionRule of the controller that `cbc launch --selection selection` starts: its
    neighbour rule (cbc_policy.launcher.selection_params), estimate timeout (config/launch/
    controller.yaml) and the policy's N_max."""
    import yaml
    from .launcher import CONFIG, selection_params
    from .policy import load_policy
    controller = selection_params(selection).get("controller", {})
    config = yaml.safe_load((CONFIG / "controller.yaml").read_text())["/**"]["ros__parameters"]
    rule = {field: controller[param] for param, field in
            (("neighbor_rule", "rule"), ("range_m", "range_m"), ("k_nearest", "k_nearest")) if param in controller}
    return SelectionRule(**rule, n_max=load_policy(policy_path).n_max, timeout_s=float(config["estimate_timeout_s"]))


def evaluate_perception(policy_path: Path, selection: str, sim: SimParams, episodes: int, duration_s: float,
                        seed: int, out: Path, models: dict | None = None) -> EpisodeMetrics:
    """Run `episodes` closed-loop episodes of the world `sim` (cbc_policy.evaluation.evaluation_world:
    two_groups, or flocking with one graph rule and start square) through the nodes; metrics per
    episode."""
    from .launcher import STOPPED_EXIT, main as launch
    sc = sim.scenario
    robots = sc.agent_range[0]
    world = ["--scenario", sc.name]
    if sc.name == "flocking":
        if sc.min_agents != sc.max_agents:
            raise ValueError(f"perception mode runs one robot count, not {sc.min_agents}-{sc.max_agents}")
        world += ["--rules", ",".join(sc.rules), "--area", repr(float(sc.area_m))]
    rule = chain_selection_rule(selection, policy_path)
    rows = []
    for e in range(episodes):
        bag = out / f"{selection}_episode{e}"
        argv = ["--robots", str(robots), *world, "--mode", "cloned", "--lockstep",
                "--duration", str(duration_s), "--seed", str(seed + e), "--selection", selection,
                "--policy", str(policy_path), "--record", str(bag), "--record-topics", RECORD_TOPICS,
                "--run-dir", str(out / "launch")]
        for key, value in (models or {}).items():
            for v in value if isinstance(value, list) else [value]:       # params: NODE=FILE, repeated
                argv += [f"--{key}", str(v)]
        code = launch(argv)
        if code == STOPPED_EXIT:
            raise CbcError(f"stopped by a signal during episode {e} of {selection} (its bag {bag} is incomplete); "
                           f"the {e} episodes before it are under {out}")
        if code != 0:
            raise CbcError(f"cbc launch {' '.join(argv)} exited with {code} (its logs are under {out / 'launch'})")
        rows.append(episode_metrics(bag, sim, seed + e, rule))
    t = min(len(r["group_distance"]) for r in rows)
    return EpisodeMetrics(np.array([r["ae"] for r in rows]), np.array([r["te"] for r in rows]),
                          np.array([r["amd"] for r in rows]), np.array([r["collisions"] for r in rows]),
                          np.array([r["collisions_group_one"] for r in rows]),
                          np.array([r["expert_collisions"] for r in rows]),
                          np.array([r["diverged"] for r in rows]),
                          np.array([r["group_distance"][:t] for r in rows]),
                          np.array([r["min_distance"][:t] for r in rows]),
                          [r["selection"] for r in rows],
                          expert_amd=np.array([r["expert_amd"] for r in rows]),
                          expert_diverged=np.array([r["expert_diverged"] for r in rows]))
