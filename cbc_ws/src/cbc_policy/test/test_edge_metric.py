import numpy as np

from cbc_policy.edge_metric import EdgeCounts, best_threshold, count_edges, counts_by_agent_number


def random_case(seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.random((4, 6, 5, 5)) < 0.3
    mask = np.ones((4, 5), bool)
    mask[1, 4] = False
    return truth, mask


def test_perfect_prediction_scores_one():
    truth, mask = random_case()
    c = count_edges(truth, truth, mask)
    assert c.precision == c.recall == c.f1 == 1.0 and c.fp == c.fn == 0


def test_empty_prediction_scores_zero():
    truth, mask = random_case()
    c = count_edges(np.zeros_like(truth), truth, mask)
    assert c.precision == 0.0 and c.recall == 0.0 and c.f1 == 0.0 and c.tp == 0


def test_diagonal_and_absent_agents_are_not_counted():
    truth, mask = random_case()
    c = count_edges(np.ones_like(truth), truth, mask)
    n_valid = 4 * 6 * 5 * 4 - 6 * (2 * 4)     # sim 1 has 4 agents: 12 pairs instead of 20
    assert c.tp + c.fp + c.fn + c.tn == n_valid


def test_counts_pool_and_split_by_agent_number():
    truth, mask = random_case(1)
    pred = np.random.default_rng(2).random(truth.shape) < 0.5
    per_n = counts_by_agent_number(pred, truth, mask)
    assert set(per_n) == {4, 5}
    total = sum(per_n.values(), EdgeCounts())
    assert total == count_edges(pred, truth, mask)


def test_best_threshold_separates_perfect_scores():
    truth, mask = random_case(3)
    scores = truth * 0.8 + 0.1
    th = best_threshold(scores, truth, mask)
    assert 0.1 < th < 0.9
    assert count_edges(scores > th, truth, mask).f1 == 1.0
