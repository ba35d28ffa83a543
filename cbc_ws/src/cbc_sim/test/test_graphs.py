"""Hand-computed cases for each interaction rule."""

import numpy as np

from cbc_sim.graphs import (adjacency_to_edges, edges_to_adjacency, group_graph, hidden_by_nearer, knn_graph,
                            range_graph, vision_graph)


def batch(points, mask=None):
    pos = np.asarray(points, float)[None]
    m = np.ones(pos.shape[:2], bool) if mask is None else np.asarray(mask, bool)[None]
    return pos, m


def test_range_rule():
    # 0 at origin, 1 at 1.0 m, 2 at 2.0 m (1.0 from agent 1), radius 1.6
    pos, mask = batch([[0, 0], [1.0, 0], [2.0, 0]])
    adj = range_graph(pos, mask, 1.6)[0].astype(int)
    assert adj.tolist() == [[0, 1, 0], [1, 0, 1], [0, 1, 0]]


def test_range_rule_ignores_padding():
    pos, mask = batch([[0, 0], [0.5, 0], [0.2, 0]], mask=[1, 1, 0])
    adj = range_graph(pos, mask, 1.6)[0].astype(int)
    assert adj.tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]


def test_knn_rule_is_directed():
    # Agent 3 is far away: its two nearest are 1 (4 m) and 0 (5 m), but nobody picks 3.
    pos, mask = batch([[0, 0], [1, 0], [0, 1.2], [5, 0]])
    adj = knn_graph(pos, mask, 2)[0].astype(int)
    assert adj.tolist() == [[0, 1, 1, 0], [1, 0, 1, 0], [1, 1, 0, 0], [1, 1, 0, 0]]
    assert (adj != adj.T).any()


def test_knn_with_fewer_agents_than_k_uses_all():
    pos, mask = batch([[0, 0], [1, 0], [9, 9]], mask=[1, 1, 0])
    adj = knn_graph(pos, mask, 2)[0].astype(int)
    assert adj.tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]


def test_vision_rule_hides_robot_behind_nearer_one():
    # From 0: robot 1 at 1 m straight ahead hides robot 2 at 2 m behind it (same bearing).
    # Robot 3 at 4 m is beyond the 3 m detection range. Robot 4 is off to the side.
    pos, mask = batch([[0, 0], [1, 0], [2, 0.05], [4, 1], [0, 1.5]])
    adj = vision_graph(pos, mask, 3.0, 0.3)[0].astype(int)
    assert adj[0].tolist() == [0, 1, 0, 0, 1]
    # From 2: robot 1 is in front (1 m), robot 0 hidden behind robot 1.
    assert adj[2, 1] == 1 and adj[2, 0] == 0
    # Half-width of robot 1 seen from 0 is asin(0.15 / 1) = 8.6 deg; robot 2's bearing 1.4 deg: hidden.
    # Moving robot 2 to a bearing of 11 deg (0.39 m off axis at 2 m) makes it visible.
    pos2, _ = batch([[0, 0], [1, 0], [2, 0.39], [4, 1], [0, 1.5]])
    assert vision_graph(pos2, mask, 3.0, 0.3)[0, 0, 2]


def test_a_robot_partly_behind_a_nearer_one_is_seen_but_not_in_full_view():
    # From 0, robot 1 at 1 m spans +-8.6 deg.  Robot 2 at 2 m spans +-4.2 deg around its bearing.
    mask = np.ones((1, 3), bool)
    behind, _ = batch([[0, 0], [1, 0], [2, 0.05]])          # bearing 1.4 deg: its centre hidden
    edge, _ = batch([[0, 0], [1, 0], [2, 0.39]])            # 11 deg < 8.6 + 4.2: an edge hidden
    clear, _ = batch([[0, 0], [1, 0], [2, 0.5]])            # 14 deg: wholly in view
    for pos, centre, part in [(behind, True, True), (edge, False, True), (clear, False, False)]:
        assert hidden_by_nearer(pos, mask, 0.3, False)[0, 0, 2] == centre
        assert hidden_by_nearer(pos, mask, 0.3, True)[0, 0, 2] == part
        assert vision_graph(pos, mask, 3.0, 0.3)[0, 0, 2] == (not centre)
        assert not hidden_by_nearer(pos, mask, 0.3, True)[0, 0, 1]       # the nearer one is never behind


def test_group_rule():
    group = np.array([[1, 1, 1, 2, 2]])
    adj = group_graph(group, np.ones((1, 5), bool))[0].astype(int)
    assert adj[:3, :3].sum() == 6 and adj[3:, 3:].sum() == 2 and adj[:3, 3:].sum() == 0


def test_edge_list_round_trip_asymmetric():
    adj = np.array([[0, 1, 0], [0, 0, 1], [1, 1, 0]], np.uint8)
    edges = adjacency_to_edges(adj)
    assert edges.tolist() == [[0, 1], [1, 2], [2, 0], [2, 1]]
    assert (edges_to_adjacency(edges, 3) == adj).all()
