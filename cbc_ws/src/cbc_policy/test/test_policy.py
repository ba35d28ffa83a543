"""Policy features, padding, cloning on generated data, the policy file."""

import numpy as np
import pytest

from cbc_sim.dataset import DatasetSpec, write_dataset
from cbc_sim.errors import InputError
from cbc_sim.params import SimParams
from cbc_policy.cloning import cloning_samples, load_episodes, selection_graph, train_policy
from cbc_policy.policy import PolicyConfig, batch_features, load_policy, neighbor_features


def test_padding_repeats_last_neighbour_nearest_first():
    pos = np.array([[2.0, 0.0], [0.5, 0.0], [1.0, 1.0]])
    vel = np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    f = neighbor_features(pos, vel, 5).reshape(5, 4)
    assert np.allclose(f[0], [0.5, 0, 0.2, 0]) and np.allclose(f[1], [1, 1, 0.3, 0]) and np.allclose(f[2], [2, 0, 0.1, 0])
    assert np.allclose(f[3], f[2]) and np.allclose(f[4], f[2])
    f2 = neighbor_features(pos, vel, 2).reshape(2, 4)          # more neighbours than slots: nearest kept
    assert np.allclose(f2[:, 0], [0.5, 1.0])
    assert neighbor_features(np.zeros((0, 2)), np.zeros((0, 2)), 4) is None
    # The vectorised version agrees.
    feats, idx = batch_features(pos[None], vel[None], np.ones((1, 3), bool), 5)
    assert idx.tolist() == [0] and np.allclose(feats[0], f.reshape(-1))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("bc") / "two_groups"
    p = SimParams()
    p.scenario.name = "two_groups"
    write_dataset(out, p, DatasetSpec(sims=30, steps=150, stride=1, seed=3), progress=False)
    return out


def test_policy_learns_the_expert_law(data, tmp_path):
    ep = load_episodes(data)
    samples = cloning_samples(ep, selection_graph(ep, "truth"), 4)
    feats, actions = samples.features, samples.actions
    # clean inputs: the MLP fits the law
    exact = PolicyConfig(epochs=8, position_noise_std_m=0.0, velocity_noise_std_mps=0.0)
    meta = train_policy(samples, exact, tmp_path / "p.npz", {"selection": "truth"}, progress=False)
    # on the 2 held-out simulations (22 trained on) 0.28-0.29 x doing nothing over seeds 0-4
    assert meta["val_action_error"] < 0.35 * meta["val_zero_action_error"]
    # the default trains on noisy inputs (robust online) and still lands well below doing nothing (0.31-0.34 x)
    noisy = train_policy(samples, PolicyConfig(epochs=8), tmp_path / "noisy.npz", {}, progress=False)
    assert noisy["val_action_error"] < 0.5 * noisy["val_zero_action_error"]
    policy = load_policy(tmp_path / "p.npz")
    assert np.allclose(policy.act(np.zeros((0, 2)), np.zeros((0, 2))), 0.0)   # alone: stand still
    # The numpy forward pass reproduces the training data's actions.
    err = np.linalg.norm(policy(feats[:500]) - actions[:500], axis=1).mean()
    assert err < 0.25 * np.linalg.norm(actions[:500], axis=1).mean()


def test_held_out_samples_are_whole_simulations_never_trained_on(data, tmp_path):
    from cbc_policy.cloning import CloningSamples
    ep = load_episodes(data)
    samples = cloning_samples(ep, selection_graph(ep, "truth"), 4)
    # every sample knows where it comes from: its action is that follower's at that step
    assert np.array_equal(samples.actions, ep.action[samples.sim, samples.step, samples.robot].astype(np.float32))
    assert ep.follower[samples.sim, samples.robot].all()
    held, split = samples.held_out()
    n_sims = ep.pos.shape[0]
    assert split == f"the last {round(n_sims / 10)} of {n_sims} simulations"
    assert set(samples.sim[held]) == set(range(n_sims - round(n_sims / 10), n_sims))
    assert not set(samples.sim[held]) & set(samples.sim[~held])
    # one recording (a bag): the last tenth of its steps
    one = CloningSamples(samples.features[:50], samples.actions[:50], np.zeros(50, int), np.arange(50),
                         np.zeros(50, int), 1, 50)
    assert one.held_out()[0].tolist() == [False] * 45 + [True] * 5
    # nothing in the held-out part: refused, nothing written
    none_held = CloningSamples(samples.features[:50], samples.actions[:50], np.zeros(50, int), np.arange(50),
                               np.zeros(50, int), 10, 50)
    with pytest.raises(InputError, match=r"field 'samples': expected follower steps with neighbours both in "
                                         r"the last 1 of 10 simulations"):
        train_policy(none_held, PolicyConfig(epochs=1), tmp_path / "p.npz", {"data": "d"}, progress=False)
    assert not (tmp_path / "p.npz").exists()


def test_policy_file_errors(tmp_path, data):
    with pytest.raises(InputError, match="policy file not found"):
        load_policy(tmp_path / "none.npz")
    np.savez(tmp_path / "bad.npz", meta=np.array('{"format": "other"}'))
    with pytest.raises(InputError, match="not a CBC policy"):
        load_policy(tmp_path / "bad.npz")
    ep = load_episodes(data)
    train_policy(cloning_samples(ep, selection_graph(ep, "truth"), 3), PolicyConfig(n_max=3, epochs=1),
                 tmp_path / "p3.npz", {}, progress=False)
    arrays = dict(np.load(tmp_path / "p3.npz"))
    arrays["meta"] = np.array(str(arrays["meta"]).replace('"n_max": 3', '"n_max": 4'))
    np.savez(tmp_path / "p4.npz", **arrays)
    with pytest.raises(InputError, match="does not fit N_max=4"):
        load_policy(tmp_path / "p4.npz")


def test_policy_trains_from_a_recorded_bag_and_names_what_a_bag_lacks(tmp_path):
    """`cbc policy train --data BAG`: one recording, validated on its last tenth of steps; a bag
    with the ground truth but no expert commands is refused by topic."""
    from pathlib import Path
    from bag_helpers import copy_ground_truth
    from cbc_policy.policy_cli import train_one
    bag = Path(__file__).resolve().parents[4] / "bags" / "sample_two_groups"
    ep = load_episodes(bag)
    steps = ep.pos.shape[1]
    held, split = cloning_samples(ep, selection_graph(ep, "truth"), 4).held_out()
    assert ep.pos.shape[0] == 1 and split == f"the last {round(steps / 10)} of {steps} steps of one run"
    meta = train_one(bag, "truth", tmp_path / "p.npz", None, PolicyConfig(epochs=10), progress=False)
    assert meta["val_samples"] == held.sum() and meta["val_action_error"] < meta["val_zero_action_error"]
    assert load_policy(tmp_path / "p.npz").meta["val_split"] == split
    copy_ground_truth(bag, tmp_path / "ground_truth_only")
    with pytest.raises(InputError, match=r"field 'topics': missing /robot_\d+/expert_cmd \(the expert's commands\)"):
        load_episodes(tmp_path / "ground_truth_only")


def test_dataset_without_actions_is_refused(tmp_path, data):
    from cbc_sim.dataset import write_npz
    arrays = dict(np.load(data / "train.npz"))
    del arrays["action"]
    write_npz(tmp_path / "train.npz", arrays)
    with pytest.raises(InputError, match="field 'action': missing array"):
        load_episodes(tmp_path)


def test_hand_made_rules_on_a_robots_own_estimates():
    from cbc_policy.policy import rule_selection
    rel = np.array([[0.45, -0.15], [-1.08, -0.58], [2.0, 0.1], [0.3, 0.1]])     # 0.47, 1.23, 2.0, 0.32 m
    assert rule_selection(rel, "range", 1.6).tolist() == [True, True, False, True]
    assert rule_selection(rel, "knn", k=2).tolist() == [True, False, False, True]
    assert rule_selection(rel, "all").all()
    assert rule_selection(np.zeros((0, 2)), "knn").shape == (0,)
    with pytest.raises(ValueError, match="unknown neighbour rule 'psychic'"):
        rule_selection(rel, "psychic")


@pytest.mark.parametrize("rule", ["knn", "range"])
def test_selector_learns_a_hand_made_rule_from_positions(data, rule):
    """The oracle-mode selector, fitted to a graph labelling, reproduces it on held-out sims."""
    from cbc_policy.cloning import fit_selector
    ep = load_episodes(data)
    graph = selection_graph(ep, rule)
    selector, figures = fit_selector(ep, graph)
    assert figures["selector_val_precision"] > 0.97 and figures["selector_val_recall"] > 0.97
    # probabilities are 0 on oneself and on absent robots
    pos = np.array([[[0.0, 0.0], [0.8, 0.0], [5.0, 5.0]]])
    prob = selector.probability(pos, np.array([[True, True, False]]))
    assert prob[0, 0, 0] == 0.0 and prob[0, 0, 2] == 0.0 and prob[0, 0, 1] > 0.5


def test_selector_with_one_class_of_labels_says_the_same_everywhere(data):
    """A GVAE that turns every edge on (the ELBO fit on this data) or none gives a constant selector."""
    from cbc_policy.selector import fit_pair_selector
    ep = load_episodes(data)
    pos = ep.pos[:2].reshape(-1, *ep.pos.shape[2:])
    mask = np.ones(pos.shape[:2], bool)
    n = pos.shape[1]
    off = np.eye(n, dtype=bool)[None]
    for value in (True, False):
        labels = np.full(pos.shape[:2] + (n,), value)
        chosen = fit_pair_selector(pos, mask, labels, mask)(pos, mask)
        assert np.array_equal(chosen, np.broadcast_to(~off if value else np.zeros_like(off), chosen.shape))
    with pytest.raises(ValueError, match="no pair to fit the selector on"):
        fit_pair_selector(pos, mask, labels, np.zeros_like(mask))


def policy_with_selector(ep, graph, out, epochs: int):
    """A policy trained on `graph` and carrying the selector fitted to it, as `cbc policy train
    --selection gvae` writes one (policy_cli.train_one, with the GVAE's graph)."""
    from cbc_policy.cloning import fit_selector
    selector, figures = fit_selector(ep, graph)
    train_policy(cloning_samples(ep, graph, 4), PolicyConfig(epochs=epochs), out, {"selection": "gvae", **figures},
                 progress=False, extra_arrays=selector.arrays())
    return out


def test_oracle_gvae_selection_runs_the_policys_selector_not_a_gvae(data, tmp_path):
    """A policy trained with a selector (as --selection gvae writes it) is evaluated in oracle
    mode without any GVAE: the selector picks the neighbours from the clone's current positions."""
    from cbc_policy.evaluation import evaluate, online_selection
    from cbc_sim.params import FOLLOWER
    from cbc_sim.scenarios import make_swarm
    ep = load_episodes(data)
    policy = load_policy(policy_with_selector(ep, selection_graph(ep, "truth"), tmp_path / "p.npz", 2))
    assert policy.selector is not None and policy.meta["selector_val_f1"] > 0.9
    sim = SimParams()
    sim.scenario.name = "two_groups"
    swarm = make_swarm(sim.validate(), 2, np.random.default_rng(0))
    chosen = online_selection(swarm, "gvae", sim, None, policy.selector)
    assert np.array_equal(chosen, policy.selector(swarm.pos, swarm.mask) & (swarm.role == FOLLOWER)[:, :, None])
    m = evaluate(policy, "gvae", sim, episodes=2, duration_s=2.0, seed=0, gvae_ckpt=None)
    assert np.isfinite(m.ae).all() and np.isfinite(m.amd).all()
    # the expert swarm from the same start: its figures do not depend on the policy evaluated
    truth = evaluate(load_policy(tmp_path / "p.npz"), "truth", sim, episodes=2, duration_s=2.0, seed=0)
    assert m.expert_amd.shape == (2,) and np.array_equal(m.expert_amd, truth.expert_amd)
    assert not m.expert_diverged.any() and (0.3 < m.expert_amd).all() and (m.expert_amd < 3.0).all()
    assert not np.array_equal(m.expert_amd, m.amd)            # the clone's own, not the expert's


def test_paired_comparison_takes_differences_episode_by_episode():
    from cbc_policy.evaluation import EpisodeMetrics, paired_comparison

    def metrics(ae, te, amd):
        z = np.zeros(len(ae))
        return EpisodeMetrics(np.array(ae), np.array(te), np.array(amd), z, z, z, z.astype(bool), z[:, None], z[:, None])

    ours = metrics([0.1, 0.2, 0.3], [1.0, 1.0, 1.0], [0.8, 0.9, 1.0])
    other = metrics([0.2, 0.2, 0.5], [0.5, 1.5, 1.0], [0.7, 1.2, 0.8])
    f = paired_comparison(ours, other)
    assert f["AE"]["other_minus_ours"] == pytest.approx(0.1) and f["AE"]["ours_lower"] == 2
    assert f["AE"]["stderr"] == pytest.approx(0.1 / np.sqrt(3)) and f["AE"]["episodes"] == 3
    assert f["TE_m"]["other_minus_ours"] == pytest.approx(0.0) and f["TE_m"]["ours_lower"] == 1
    # AMD: distance from the desired 0.8 m, ours 0 / 0.1 / 0.2 against 0.1 / 0.4 / 0.0
    assert f["AMD_error_m"]["other_minus_ours"] == pytest.approx(0.2 / 3) and f["AMD_error_m"]["ours_lower"] == 2
    with pytest.raises(ValueError, match="the same episodes: 3 against 2"):
        paired_comparison(ours, metrics([0.1, 0.2], [1.0, 1.0], [0.8, 0.8]))


def test_evaluation_reports_ours_against_each_selection_on_the_same_episodes(data, tmp_path, capsys):
    """With ours among the selections, the report pairs every other one with it, episode by
    episode, and the JSON carries the per-episode figures the pairing is computed from."""
    import json
    from cbc_policy.policy_cli import evaluate_policies
    ep = load_episodes(data)
    policy_with_selector(ep, selection_graph(ep, "truth"), tmp_path / "gvae.npz", 1)
    knn = selection_graph(ep, "knn")
    train_policy(cloning_samples(ep, knn, 4), PolicyConfig(epochs=1), tmp_path / "knn.npz", {}, progress=False)
    evaluate_policies({"gvae": tmp_path / "gvae.npz", "knn": tmp_path / "knn.npz"}, "two_groups", 3, 2.0, 0,
                      None, tmp_path / "results")
    out = tmp_path / "results" / "policy_eval"
    doc = json.loads((out / "policy_eval.json").read_text())["figures"]
    ours, theirs = (np.array(doc["summary"][s]["per_episode"]["AE"]) for s in ("gvae", "knn"))
    assert ours.shape == (3,) and ours.mean() == pytest.approx(doc["summary"]["gvae"]["AE"][0])
    assert doc["paired_with_gvae"]["knn"]["AE"]["other_minus_ours"] == pytest.approx((theirs - ours).mean())
    assert set(doc["paired_with_gvae"]) == {"knn"}
    assert "Ours against each selection, episode by episode" in (out / "policy_eval.md").read_text()
    # `cbc policy eval` runs it without a GVAE (the policy's selector selects); one without a selector
    # needs --gvae, and says so before any episode
    from cbc_policy import policy_cli
    common = ["--episodes", "1", "--duration", "1", "--results", str(tmp_path / "cli")]
    assert policy_cli.main(["eval", "--policy", f"gvae={tmp_path / 'gvae.npz'}", *common]) == 0
    assert policy_cli.main(["eval", "--policy", f"gvae={tmp_path / 'knn.npz'}", *common]) == 2
    assert "knn.npz, a gvae policy without a selector of its own" in capsys.readouterr().err


def test_flocking_evaluation_world_keeps_the_expert_together():
    """The oracle evaluation's flocking world starts compact enough for the range rule to hold the
    expert swarm together, so that its AMD and divergence mean something (evaluation docstring);
    the datasets' 6-m square lets it fall apart."""
    from cbc_policy.evaluation import DIVERGENCE_M, evaluation_world, pair_distances_m
    from cbc_sim.scenarios import make_swarm

    def expert_runs(area_m: float) -> tuple[np.ndarray, np.ndarray]:
        sim = evaluation_world("flocking", 5, area_m)
        swarm = make_swarm(sim, 40, np.random.default_rng(3))
        dists = []
        for _ in range(int(30.0 / sim.dt_s)):
            cmd, _ = swarm.expert_command()
            swarm.step(cmd)
            dists.append(pair_distances_m(swarm.pos))
        dists = np.stack(dists, 1)                              # [B, T, pairs]
        return dists.mean((1, 2)), (dists.max((1, 2)) > DIVERGENCE_M)

    amd, diverged = expert_runs(evaluation_world("flocking").scenario.area_m)
    assert diverged.mean() <= 0.1 and 0.7 < np.median(amd) < 1.1
    amd_spread, diverged_spread = expert_runs(6.0)
    assert diverged_spread.mean() > 0.8 and np.median(amd_spread) > 2.0


def test_flocking_bench_reports_its_start_square(tmp_path):
    """`cbc bench policy --scenario flocking`: the world's start square is in the markdown and,
    as the same figure, in the JSON."""
    import json
    from cbc_policy import policy_cli
    params = SimParams()
    params.scenario.min_agents = params.scenario.max_agents = 5
    params.scenario.area_m = 2.0
    write_dataset(tmp_path / "flocking", params.validate(), DatasetSpec(sims=10, steps=60, stride=1, seed=0),
                  progress=False)
    rc = policy_cli.bench_main(["--data", str(tmp_path / "flocking"), "--selections", "truth", "--scenario",
                                "flocking", "--area", "2.5", "--epochs", "1", "--episodes", "2", "--duration", "2",
                                "--results", str(tmp_path / "results")])
    assert rc == 0
    out = tmp_path / "results" / "bench_policy"
    assert json.loads((out / "bench_policy.json").read_text())["figures"]["start_area_m"] == 2.5
    report = (out / "bench_policy.md").read_text()
    assert "started in a 2.5-m square" in report
    # the budget names what was trained on and where the held-out AE comes from
    assert "training samples x 1 epochs" in report and "on the last 1 of 8 simulations" in report


@pytest.mark.parametrize("command", ["eval", "bench"])
def test_a_flocking_start_square_too_small_is_refused_before_any_work(data, tmp_path, capsys, command):
    from cbc_policy import policy_cli
    results = tmp_path / "results"
    common = ["--scenario", "flocking", "--area", "0.5", "--results", str(results)]
    if command == "eval":
        rc = policy_cli.main(["eval", "--policy", f"truth={tmp_path / 'never_read.npz'}", *common])
    else:
        rc = policy_cli.bench_main(["--data", str(data), "--selections", "truth", *common])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--area=0.5 is invalid: expected a start square that holds 5 agents 0.4 m apart" in err, err
    assert not results.exists() or not any(results.rglob("*.npz"))      # no policy trained


def test_policy_train_with_gvae_selection_writes_its_selector(data, tmp_path):
    """`cbc policy train --selection gvae` (train_one), with the committed GVAE: the policy file
    carries the selector and its held-out agreement with the GVAE graph."""
    from pathlib import Path
    from cbc_policy.policy_cli import train_one
    gvae = Path(__file__).resolve().parents[4] / "models" / "gvae_cpu.pt"
    meta = train_one(data, "gvae", tmp_path / "gvae.npz", gvae, PolicyConfig(epochs=1), progress=False)
    assert 0.0 <= meta["selector_val_f1"] <= 1.0
    policy = load_policy(tmp_path / "gvae.npz")
    assert policy.selector is not None and policy.meta["selection"] == "gvae"
    truth = train_one(data, "truth", tmp_path / "truth.npz", None, PolicyConfig(epochs=1), progress=False)
    assert "selector_val_f1" not in truth and load_policy(tmp_path / "truth.npz").selector is None
