"""GVAE and baselines: shapes, masks, checkpoints, bad input, and what it learns."""

import copy
import dataclasses
import json
import subprocess

import numpy as np
import pytest
import torch

from cbc_sim.dataset import DatasetSpec, load_dataset, write_dataset
from cbc_sim.errors import InputError
from cbc_sim.params import SimParams
from cbc_policy.baselines import velocity_correlation_scores
from cbc_policy.edge_metric import count_edges
from cbc_policy.graph_training import build_model, load_checkpoint, model_from_checkpoint, predict_edges, train
from cbc_policy.gvae import GVAE, GVAEConfig


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("gdata") / "d"
    write_dataset(out, SimParams(), DatasetSpec(sims=40, steps=24, seed=2), progress=False)
    return out


def tiny_config(**kw):
    return GVAEConfig(hidden=16, heads=4, batch_size=8, epochs=1, window=12, **kw)


@pytest.mark.parametrize("steps, agents, far_pull", [(8, 3, False), (13, 9, False), (30, 5, False), (13, 9, True)])
def test_any_length_and_agent_number_and_padding(steps, agents, far_pull):
    torch.manual_seed(0)
    model = GVAE(tiny_config(far_pull=far_pull))
    x = torch.randn(2, steps, agents, 4)
    mask = torch.ones(2, agents, dtype=torch.bool)
    mask[1, -1] = False
    prob = model.edge_probability(x, mask)
    assert prob.shape == (2, steps, agents, agents)
    assert torch.all(prob[:, :, torch.arange(agents), torch.arange(agents)] == 0)
    assert torch.all(prob[1, :, -1, :] == 0) and torch.all(prob[1, :, :, -1] == 0)
    loss, stats = model.loss(x, mask)
    assert torch.isfinite(loss) and stats["nll"] > 0
    # Padded agents do not change what the others get.
    x2 = x.clone()
    x2[1, :, -1] = 100.0
    assert torch.allclose(model.edge_probability(x2, mask)[1], prob[1], atol=1e-5)


def test_attention_is_directed():
    torch.manual_seed(1)
    model = GVAE(tiny_config())
    x = torch.randn(1, 10, 4, 4)
    emb = model.encoder(model.normalizer(x), torch.ones(1, 4, 4, dtype=torch.bool) & ~torch.eye(4, dtype=torch.bool))
    assert not torch.allclose(emb, emb.transpose(2, 3))


def test_train_checkpoint_resume_and_eval(data, tmp_path):
    d = load_dataset(data)
    cfg = tiny_config()
    model = build_model("gvae", cfg.to_dict())
    res = train(model, cfg, d["train"], d["val"], tmp_path / "run", progress=False, meta={"max_agents": 9, "dt_s": d["train"].dt})
    assert res.epochs_run == 1 and (tmp_path / "run" / "best.pt").exists()
    cfg.epochs = 2
    res2 = train(build_model("gvae", cfg.to_dict()), cfg, d["train"], d["val"], tmp_path / "run", resume=True,
                 progress=False, meta={"max_agents": 9, "dt_s": d["train"].dt})
    assert res2.epochs_run == 1 and len(res2.history) == 2
    loaded, ck = model_from_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["epoch"] == 2
    # Normalisation statistics travel in the checkpoint.
    assert torch.equal(loaded.normalizer.pos_scale, model.normalizer.pos_scale)
    assert float(loaded.normalizer.vel_scale) != 1.0
    prob = predict_edges(loaded, d["test"])
    assert prob.shape == d["test"].adj.shape and np.isfinite(prob).all()
    proc = subprocess.run(["cbc", "gvae", "eval", "--ckpt", str(tmp_path / "run"), "--data", str(data), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"precision", "recall", "f1", "tp", "fp", "fn", "tn", "by_agents"} <= set(out)


def test_corrupt_and_mismatched_checkpoints_are_refused(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"hello": 1}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not a CBC graph-model checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    from cbc_policy.graph_training import save_checkpoint
    model = GVAE(tiny_config())
    save_checkpoint(tmp_path / "m.pt", model, tiny_config(), None, 1, [], {})
    ck = torch.load(tmp_path / "m.pt", weights_only=False)
    ck["config"]["hidden"] = 32
    torch.save(ck, tmp_path / "m2.pt")
    with pytest.raises(InputError, match="does not match a gvae model"):
        model_from_checkpoint(tmp_path / "m2.pt")
    proc = subprocess.run(["cbc", "gvae", "eval", "--ckpt", str(bad), "--data", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not a readable checkpoint" in proc.stderr and "Traceback" not in proc.stderr


def test_dataset_errors_name_file_and_field(data, tmp_path):
    src = dict(np.load(data / "train.npz"))
    src["vel"][0, 0, 0, 0] = np.inf
    (tmp_path / "ds").mkdir()
    from cbc_sim.dataset import write_npz
    write_npz(tmp_path / "ds" / "train.npz", src)
    write_npz(tmp_path / "ds" / "val.npz", dict(np.load(data / "val.npz")))
    proc = subprocess.run(["cbc", "gvae", "train", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "train.npz, field 'vel': NaN or inf" in proc.stderr


def test_more_agents_than_checkpoint_refused(data, tmp_path):
    from cbc_policy.graph_training import save_checkpoint
    from cbc_policy.gvae_cli import evaluate_checkpoint
    save_checkpoint(tmp_path / "m.pt", GVAE(tiny_config()), tiny_config(), None, 1, [], {"max_agents": 2, "dt_s": 1 / 6})
    with pytest.raises(InputError, match="more than the checkpoint was trained for"):
        evaluate_checkpoint(tmp_path / "m.pt", data)


@pytest.mark.parametrize("method", ["nri", "dnri", "gat", "imma", "gst"])
def test_baselines_train_and_score(method, data, tmp_path):
    d = load_dataset(data)
    from cbc_policy.baselines import BaselineConfig
    cfg = BaselineConfig(hidden=16, batch_size=8, epochs=1, window=12)
    model = build_model(method, cfg.to_dict())
    train(model, cfg, d["train"], d["val"], tmp_path / method, progress=False)
    prob = predict_edges(model, d["test"])
    assert prob.shape == d["test"].adj.shape and np.isfinite(prob).all()


def test_baseline_temperature_is_fixed_unless_annealed_and_training_ends_at_tau_end(data, tmp_path):
    from cbc_policy.baselines import BaselineConfig
    assert BaselineConfig(tau=0.5).temperature(0.0) == BaselineConfig(tau=0.5).temperature(1.0) == 0.5
    cfg = BaselineConfig(tau=1.0, tau_end=0.25)
    assert [cfg.temperature(p) for p in (0.0, 0.5, 1.0, 2.0)] == pytest.approx([1.0, 0.5, 0.25, 0.25])
    for bad in ({"tau": 0.0}, {"tau_end": -1.0}):
        with pytest.raises(ValueError, match="must be > 0"):
            BaselineConfig(**bad)
    d = load_dataset(data)
    cfg = BaselineConfig(hidden=16, heads=2, batch_size=8, epochs=3, window=12, tau=1.0, tau_end=0.25)
    model = build_model("gst", cfg.to_dict())
    seen = []
    original = model.config.temperature
    model.config.temperature = lambda progress: seen.append(original(progress)) or seen[-1]
    train(model, cfg, d["train"], d["val"], tmp_path / "gst", progress=False)
    assert seen[0] == pytest.approx(1.0) and seen[-1] == pytest.approx(0.25)


def padded_batch(agents=(5, 3), steps=12, seed=0):
    """Random states [B, T, N, 4] with the last agents of each simulation absent."""
    n = max(agents)
    x = torch.randn(len(agents), steps, n, 4, generator=torch.Generator().manual_seed(seed))
    mask = torch.tensor([[k < a for k in range(n)] for a in agents])
    return x * mask[:, None, :, None], mask


def test_imma_attention_is_a_softmax_over_each_agents_others():
    from cbc_policy.baselines import IMMA, BaselineConfig
    from cbc_policy.gvae import pair_mask
    model = IMMA(BaselineConfig(hidden=16, window=12, layers=3))
    x, mask = padded_batch()
    valid = pair_mask(mask)
    att = model.attention(model.normalizer(x), valid)
    assert att.shape == (2, 5, 5, 3)
    assert torch.all(att[~valid] == 0)
    rows = att.sum(2)                                  # [B, N, L]
    present = mask[:, :, None].expand_as(rows)
    assert torch.allclose(rows[present], torch.ones(())) and torch.all(rows[~present] == 0)
    # The score is the largest layer's weight times the row's number of others: with one
    # layer a row's scores add up to that number, with more layers to at least it.
    others = valid.sum(-1).float()[:, None].expand(2, 12, 5)
    assert torch.all(model.edge_probability(x, mask).sum(-1) >= others - 1e-5)
    one_layer = IMMA(BaselineConfig(hidden=16, window=12, layers=1))
    score = one_layer.edge_probability(x, mask)
    assert score.shape == (2, 12, 5, 5) and torch.allclose(score.sum(-1), others, atol=1e-5)
    assert torch.all(score.permute(1, 0, 2, 3)[:, ~valid] == 0)
    with pytest.raises(ValueError, match="windows of exactly 12 steps"):
        model.attention(model.normalizer(x[:, :8]), valid)


def test_gst_samples_at_most_one_neighbour_per_head_and_never_an_absent_one():
    from cbc_policy.baselines import GST, BaselineConfig
    from cbc_policy.gvae import pair_mask
    torch.manual_seed(0)
    model = GST(BaselineConfig(hidden=16, heads=2))
    x, mask = padded_batch()
    valid = pair_mask(mask)
    xn = model.normalizer(x)
    logits = model.choices(*model._features(xn), valid)           # [B, T, N, heads, N + 1]
    assert logits.shape == (2, 12, 5, 2, 6)
    pick = torch.nn.functional.gumbel_softmax(logits, tau=0.5, hard=True).argmax(-1)
    column_ok = torch.cat([valid, torch.ones(2, 5, 1, dtype=torch.bool)], -1)   # others or the ghost
    b, t, i, h = torch.meshgrid(*[torch.arange(k) for k in pick.shape], indexing="ij")
    assert column_ok[b, i, pick].all()
    prob = model.edge_probability(x, mask)                        # P(some head picks j)
    assert prob.shape == (2, 12, 5, 5) and torch.all((prob >= 0) & (prob <= 1))
    assert torch.all(prob.permute(1, 0, 2, 3)[:, ~valid] == 0) and torch.all(prob.permute(1, 0, 2, 3)[:, valid] > 0)
    with pytest.raises(ValueError, match="multiple of heads"):
        GST(BaselineConfig(hidden=18, heads=4))


def test_velocity_correlation_finds_a_follower():
    # Agent 1 copies agent 0's velocity one step later; agent 2 moves independently.
    rng = np.random.default_rng(0)
    v0 = rng.normal(size=(1, 30, 1, 2))
    vel = np.concatenate([v0, np.roll(v0, 1, axis=1), rng.normal(size=(1, 30, 1, 2))], axis=2)
    s = velocity_correlation_scores(vel, np.ones((1, 3), bool))
    assert s[0, 15, 1, 0] > 0.9 and s[0, 15, 1, 2] < 0.6


def test_expert_law_oracle_recovers_the_graph(data):
    # The simulator's velocities are an exact function of positions and graph: knowing the
    # law, one subset per row reproduces them (misses only where the law's pull is 0).
    from cbc_policy.baselines import expert_law_scores
    test = load_dataset(data)["test"]
    s = expert_law_scores(test.pos, test.vel, test.mask, test.meta["params"])
    c = count_edges(s > 0.5, test.adj, test.mask)
    assert c.precision > 0.99 and c.recall > 0.95
    leader = np.broadcast_to((test.extra["role"] == 1)[:, None, :], s.shape[:3])
    assert s[leader].sum() == 0          # the leader's velocity comes from its path, not a subset


def test_expert_law_oracle_bad_input():
    from cbc_policy.baselines import expert_law_scores
    pos, vel, mask = np.zeros((1, 2, 3, 2)), np.zeros((1, 2, 3, 2)), np.ones((1, 3), bool)
    with pytest.raises(ValueError, match="expert"):
        expert_law_scores(pos, vel, mask, {"robot": {"max_speed_mps": 0.2}})
    big = np.zeros((1, 2, 13, 2))
    with pytest.raises(ValueError, match="at most 12 agents"):
        expert_law_scores(big, big, np.ones((1, 13), bool), SimParams().to_dict())


def test_pair_law_is_found_without_labels(data):
    # Consensus fit on the training split's trajectories only: it must find the simulator's
    # law (gain 0.5, -gain * spacing^3 on 1/d^3, nothing on the other basis functions) and
    # with it the test graph, with no edge on the leader's row (no subset explains its path).
    from cbc_policy.pair_law import BASIS, fit_pair_law
    from cbc_sim.params import ExpertParams
    splits = load_dataset(data)
    train, test = splits["train"], splits["test"]
    law = fit_pair_law(train.pos, train.vel, train.mask, seed=0, trials=1500)
    e = ExpertParams()
    truth = np.zeros(len(BASIS))
    truth[BASIS.index("1")], truth[BASIS.index("1/d^3")] = e.flock_gain, -e.flock_gain * e.spacing_m ** 3
    np.testing.assert_allclose(law.coef, truth, atol=1e-3)
    adj, explained = law.neighbours(test.pos, test.vel, test.mask)
    c = count_edges(adj > 0.5, test.adj, test.mask)
    assert c.precision > 0.99 and c.recall > 0.95
    leader = np.broadcast_to((test.extra["role"] == 1)[:, None, :], adj.shape[:3])
    assert adj[leader].sum() == 0 and not explained[leader].any()


def test_pair_law_bad_input():
    from cbc_policy.pair_law import best_neighbour_subsets, fit_pair_law
    with pytest.raises(ValueError, match=r"\[S, T, N, 2\]"):
        fit_pair_law(np.zeros((2, 5, 3, 2)), np.zeros((2, 5, 3, 3)), np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="moving rows"):          # a swarm that never moves
        fit_pair_law(np.random.default_rng(0).normal(size=(2, 5, 3, 2)), np.zeros((2, 5, 3, 2)),
                     np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="at most 12 agents"):
        best_neighbour_subsets(np.zeros((1, 13, 13, 2)), np.zeros((1, 13, 2)), np.ones((1, 13), bool), 0.2)


def test_exact_posterior_gvae_learns_the_graph(data, tmp_path):
    # posterior_fit="exact": the pair-law decoder is fitted on the training split (no labels)
    # and the encoder's posterior is fitted to the decoder's exact posterior.
    torch.manual_seed(0)
    splits = load_dataset(data)
    cfg = GVAEConfig(hidden=32, heads=4, batch_size=4, epochs=30, window=12, lr=3e-3, posterior_fit="exact")
    model = build_model("gvae", cfg.to_dict())
    train(model, cfg, splits["train"], splits["val"], tmp_path / "run", progress=False)
    test = splits["test"]
    prob = predict_edges(model, test)
    c = count_edges(prob > 0.5, test.adj, test.mask)
    all_positive = count_edges(np.ones(test.adj.shape, bool), test.adj, test.mask)
    assert c.f1 > all_positive.f1 + 0.15            # measured: 0.745 against 0.411
    reloaded, _ = model_from_checkpoint(tmp_path / "run" / "last.pt")
    np.testing.assert_allclose(reloaded.decoder.coef.numpy()[[0, 4]], [0.5, -0.256], atol=1e-3)
    np.testing.assert_allclose(predict_edges(reloaded, test), prob, atol=1e-6)


def test_exact_posterior_gvae_bad_input(data, tmp_path):
    with pytest.raises(ValueError, match="posterior_fit"):
        GVAE(tiny_config(posterior_fit="exactly"))
    splits = load_dataset(data)
    still = copy.copy(splits["train"])
    still.vel = np.zeros_like(still.vel)             # nothing moves: no law to fit
    cfg = tiny_config(posterior_fit="exact")
    with pytest.raises(InputError, match="'vel'.*moving rows"):
        train(GVAE(cfg), cfg, still, splits["val"], tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "last.pt").exists()


def test_rank_shares_are_equal_and_deal_out_every_simulation():
    from cbc_policy.graph_training import rank_share
    order = np.random.default_rng(0).permutation(33)
    shares = [rank_share(order, rank, 2) for rank in range(2)]
    assert [len(s) for s in shares] == [17, 17]            # DDP: the same number of batches per rank
    assert set(np.concatenate(shares)) == set(range(33))
    assert len(set(shares[0]) & set(shares[1])) == 1        # one simulation wrapped round, as DistributedSampler
    assert np.array_equal(rank_share(order, 0, 1), order)
    assert [len(rank_share(order[:1], r, 3)) for r in range(3)] == [1, 1, 1]


def test_torchrun_trains_with_two_processes_on_an_uneven_split(tmp_path):
    # 33 training simulations in batches of 16: unequal shares gave one rank a batch more and
    # DDP's gradient all-reduce failed (gloo) or would hang (NCCL)
    import os
    import shutil
    write_dataset(tmp_path / "d", SimParams(), DatasetSpec(sims=41, steps=16, seed=4), progress=False)
    assert len(load_dataset(tmp_path / "d", splits=("train",))["train"].pos) == 33
    proc = subprocess.run(["torchrun", "--standalone", "--nproc-per-node", "2", shutil.which("cbc"), "gvae", "train",
                           "--data", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--epochs", "2",
                           "--batch-size", "16", "--device", "cpu"],
                          capture_output=True, text=True, timeout=300,
                          # gloo's own connections on loopback too (torchrun --standalone's store already is)
                          env={**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("trained 2 epochs") == 1, proc.stdout       # rank 0 reports, alone
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2] and all(np.isfinite(h["train_loss"]) for h in history)
    model, ck = model_from_checkpoint(tmp_path / "run" / "best.pt")
    assert ck["epoch"] in (1, 2) and ck["meta"]["max_agents"] == 9


def test_bench_graph_writes_the_table_with_the_non_learning_rows(data, tmp_path):
    from cbc_policy import bench_graph
    assert bench_graph.main(["--data", str(data), "--methods", "pair_law,expert_law_oracle,all_positive",
                             "--results", str(tmp_path)]) == 0
    out = tmp_path / "bench_graph"
    summary = json.loads((out / "bench_graph.json").read_text())["figures"]["summary"]
    assert summary["pair_law"]["f1"] > 0.95 and summary["all_positive"]["precision"] < 0.6
    assert len(summary["pair_law"]["law"]["coef"]) == 5
    assert "pair-law consensus" in (out / "bench_graph.md").read_text() and (out / "f1_vs_agents.png").exists()
    assert bench_graph.main(["--data", str(data), "--methods", "pair_law,nope", "--results", str(tmp_path)]) == 2


# The known defects' xfails take an AssertionError only: a timeout (pytest-timeout's 900 s, which
# both reached beside a benchmark on 2026-12-21), a crash or an import error fails the run.
ELBO_OVERFITS_TO_TOLERATED_EDGES = pytest.mark.xfail(strict=True, raises=AssertionError, reason="known defect (issue 4): after 250 steps on one batch of 8 simulations "
                   "the GVAE's edge F1 is 0.42 (precision 0.31, recall 0.62): it keeps edges the pull decoder "
                   "tolerates instead of the graph")


# The exact fit's decoder is the pair law, fitted without labels on the module's 32 training
# simulations (a law fitted on the 8 of the batch alone is wrong: its own posterior there has F1
# 0.71); what then overfits the batch is the encoder.  Measured: F1 0.999 after 250 steps, 14 s.
@pytest.mark.parametrize("posterior_fit", [pytest.param("elbo", marks=ELBO_OVERFITS_TO_TOLERATED_EDGES), "exact"])
def test_overfits_one_small_batch(data, posterior_fit):
    torch.manual_seed(0)
    d = load_dataset(data, splits=("train",))["train"]
    sub = copy.copy(d)
    sub.pos, sub.vel, sub.adj, sub.mask = d.pos[:8], d.vel[:8], d.adj[:8], d.mask[:8]
    from cbc_policy.graph_training import trajectories_tensors
    x, m = trajectories_tensors(sub)
    model = GVAE(dataclasses.replace(GVAEConfig.preset("cpu"), posterior_fit=posterior_fit))
    model.normalizer.fit(x, m)
    model.fit_decoder(*trajectories_tensors(d))          # the pair law; nothing for the ELBO's decoder
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    for it in range(250):
        model.train()
        model.warmup = it < 60
        loss, _ = model.loss(x, m)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    assert count_edges(predict_edges(model, sub) > 0.5, sub.adj, sub.mask).f1 > 0.9


def test_infer_writes_graph_bag_from_sample(tmp_path):
    from pathlib import Path

    from cbc_sim.bag import open_bag, read_messages
    from cbc_policy.graph_training import save_checkpoint
    sample = Path(__file__).resolve().parents[4] / "bags" / "sample_two_groups"
    save_checkpoint(tmp_path / "m.pt", GVAE(tiny_config()), tiny_config(), None, 1, [], {"max_agents": 9, "dt_s": 1 / 6})
    proc = subprocess.run(["cbc", "gvae", "infer", "--ckpt", str(tmp_path / "m.pt"), "--bag", str(sample),
                           "--out", str(tmp_path / "graph")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    msgs = [m for _, _, m in read_messages(open_bag(tmp_path / "graph"), ["/swarm/inferred_graph"])]
    assert len(msgs) == 121 and msgs[0].num_agents == 5 and len(msgs[0].edge_probability) == 25
    again = subprocess.run(["cbc", "gvae", "infer", "--ckpt", str(tmp_path / "m.pt"), "--bag", str(sample),
                            "--out", str(tmp_path / "graph")], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "does not exist yet" in again.stderr
    bad = subprocess.run(["cbc", "gvae", "infer", "--ckpt", str(tmp_path / "m.pt"), "--bag", str(tmp_path / "nobag"),
                          "--out", str(tmp_path / "g2")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "bag not found" in bad.stderr


ELBO_KEEPS_EVERY_EDGE = pytest.mark.xfail(strict=True, raises=AssertionError, reason="known defect (issue 4): with 160 training simulations (24 epochs, "
                   "127 s on the 2-core sandbox, 2026-12-23; 29 s on a faster one) the posterior is still 'every edge on', "
                   "F1 equal to all positive, and 104 epochs in the whole 120 s on that faster machine end the same "
                   "(2026-12-24); on the 1600-simulation benchmark F1 0.52 +- 0.06 over 3 seeds (2026-12-13), "
                   "0.47 +- 0.02 with every edge on in 2 of 3 seeds (2026-12-24)")


# "Within 2 minutes" is the training's budget (`train(time_limit_s=...)`: no epoch starts after
# it), not a timed assert: 100 s for the epochs leaves room for the last epoch and, for the exact
# fit, the pair law's fit before them (5-11 s here).  The exact fit's validation F1 passed
# all-positive's after 4 epochs (23.5 s with a closed-loop evaluation beside it, 2026-12-24); alone
# its 24 epochs took 32 s on a fast 2-core machine, test F1 0.844 against all-positive's 0.556.
@pytest.mark.slow
@pytest.mark.parametrize("posterior_fit", [pytest.param("elbo", marks=ELBO_KEEPS_EVERY_EDGE), "exact"])
def test_beats_all_positive_on_a_small_dataset_within_two_minutes(tmp_path, posterior_fit):
    write_dataset(tmp_path / "d", SimParams(), DatasetSpec(sims=200, steps=50, seed=3), progress=False)
    d = load_dataset(tmp_path / "d")
    config = dataclasses.replace(GVAEConfig.preset("cpu"), posterior_fit=posterior_fit)
    torch.manual_seed(0)
    model = build_model("gvae", config.to_dict())
    train(model, config, d["train"], d["val"], tmp_path / "run", progress=False, meta={"max_agents": 9},
          time_limit_s=100)
    model, _ = model_from_checkpoint(tmp_path / "run" / "best.pt")
    test = d["test"]
    gvae_f1 = count_edges(predict_edges(model, test) > 0.5, test.adj, test.mask).f1
    all_positive_f1 = count_edges(np.ones_like(test.adj, bool), test.adj, test.mask).f1
    assert gvae_f1 > all_positive_f1, f"GVAE F1 {gvae_f1:.3f} vs all positive {all_positive_f1:.3f}"
