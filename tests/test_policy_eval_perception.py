"""`cbc policy eval --mode perception` (issue 7): closed-loop episodes through the real nodes,
with the policy's selection made by the chain, and the Table II figures from the bag."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from conftest import REPO, running_nodes

POLICY = str(REPO / "models" / "policy_cpu.npz")


def policy_eval(tmp_path, *extra, timeout=300):
    cmd = ["cbc", "policy", "eval", "--mode", "perception", "--results", str(tmp_path / "results"), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("extra, expected", [
    (["--policy", f"knn={POLICY}", "--scenario", "flocking", "--robots", "6"], "--robots=6 is invalid: expected 3-5"),
    (["--policy", f"range={POLICY}", "--scenario", "flocking", "--area", "0.3"], "--area=0.3 is invalid"),
    (["--policy", f"knn={POLICY}", "--robots", "6"], "--robots=6 is invalid: expected 3-5"),
    (["--policy", f"gvae={POLICY}"], "--attention=None is invalid: expected gvae=ATTENTION.onnx"),
    (["--policy", f"truth={POLICY}", "--scenario", "flocking"], "--attention=None is invalid: expected "
     "truth=ATTENTION.onnx: an attention net trained on flocking labels"),
    (["--policy", f"knn={POLICY}", "--detector", "/nonexistent.onnx"], "--detector='/nonexistent.onnx' is invalid"),
    (["--policy", f"knn={POLICY}", "--mode", "dream"], "--mode='dream' is invalid: expected oracle or perception"),
    (["--policy", f"knn={POLICY}", "--params", "estimator=/nonexistent/fitted.yaml"],
     "/nonexistent/fitted.yaml: cannot read parameters file"),
    (["--policy", f"knn={POLICY}", "--mode", "oracle", "--params", "estimator=fitted.yaml"],
     "expected --mode perception"),
])
def test_bad_perception_eval_input_is_refused_before_anything_starts(tmp_path, extra, expected):
    proc = policy_eval(tmp_path, *extra, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert expected in proc.stderr, proc.stderr
    assert not (tmp_path / "results").exists() or not any((tmp_path / "results").rglob("*.bag*"))


@pytest.mark.slow
def test_one_knn_episode_through_the_nodes(tmp_path):
    proc = policy_eval(tmp_path, "--policy", f"knn={POLICY}", "--robots", "3", "--episodes", "1",
                       "--duration", "4", "--seed", "5")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert running_nodes() == [], "orphan processes"
    out = tmp_path / "results" / "policy_eval_perception"
    summary = json.loads((out / "policy_eval_perception.json").read_text())["figures"]["summary"]["knn"]
    assert np.isfinite(summary["AE"]).all() and np.isfinite(summary["TE_m"]).all()
    assert 0.0 < summary["AMD_m"][0] < 3.0
    # the expert swarm of the same world beside it (group I of two_groups stays together)
    assert 0.3 < summary["expert_AMD_m"][0] < 3.0 and summary["expert_diverged"] == 0, summary
    assert "and diverges in 0 of 1" in (out / "policy_eval_perception.md").read_text()
    assert (out / "episodes" / "knn_episode0").is_dir()
    # The chain selected as K-nearest does: every detection passed, the rule on the estimates.
    logs = {p.name: p.read_text() for p in (out / "episodes" / "launch").rglob("robot_1_*.log")}
    assert "neighbour rule knn" in logs["robot_1_controller.log"]
    assert "threshold:=0.0" in logs["robot_1_attention.log"]
    assert "perception mode" in (out / "policy_eval_perception.md").read_text()
    # With 3 robots K-nearest is the true graph: the chain acts on the two others, few phantoms.
    chain = summary["selection_in_loop"]
    assert chain["messages"] > 0 and chain["precision"] > 0.5 and chain["recall"] > 0.5, chain
    assert "selection in the loop" in (out / "policy_eval_perception.md").read_text()


@pytest.mark.slow
def test_one_flocking_episode_through_the_nodes_runs_the_evaluation_world(tmp_path):
    """Perception mode in flocking: sim_node builds the evaluation's flocking world (its graph rule
    and start square, from cbc launch --rules --area), the same one the metrics rebuild offline,
    and the chain drives every follower."""
    from cbc_policy.evaluation import FLOCKING_START_AREA_M, evaluation_world
    from cbc_policy.perception_eval import expert_run, ground_truth_series
    proc = policy_eval(tmp_path, "--policy", f"range={POLICY}", "--scenario", "flocking", "--robots", "3",
                       "--episodes", "1", "--duration", "3", "--seed", "7")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert running_nodes() == [], "orphan processes"
    out = tmp_path / "results" / "policy_eval_perception"
    sim_log = (out / "episodes" / "launch").rglob("sim.log")
    assert "flocking: 3 robots (rules range, start square 2 m)" in next(sim_log).read_text()
    gt = ground_truth_series(out / "episodes" / "range_episode0")
    start, followers = expert_run(evaluation_world("flocking", 3, FLOCKING_START_AREA_M), 7, 1)
    np.testing.assert_allclose(gt["pos"][0], start[0], atol=1e-9)   # the same start as the offline world
    assert followers.tolist() == [False, True, True]
    logs = {p.name for p in (out / "episodes" / "launch").rglob("robot_*_controller.log")}
    assert logs == {"robot_1_controller.log", "robot_2_controller.log"}
    summary = json.loads((out / "policy_eval_perception.json").read_text())["figures"]["summary"]["range"]
    assert np.isfinite(summary["AE"]).all() and 0.0 < summary["AMD_m"][0] < 3.0
    assert "3 robots, the range rule, started in a 2-m square" in (out / "policy_eval_perception.md").read_text()
