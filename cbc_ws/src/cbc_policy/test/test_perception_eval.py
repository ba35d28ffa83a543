"""Perception-mode metrics from a recorded bag: exact on an expert run, refused on a broken one."""

import numpy as np
import pytest

from cbc_sim.bag import BagWriter, open_bag
from cbc_sim.errors import InputError
from cbc_sim.params import SimParams
from cbc_sim.record import record_expert_bag
from cbc_policy.perception_eval import episode_metrics

from bag_helpers import copy_ground_truth


def two_groups() -> SimParams:
    p = SimParams()
    p.scenario.name = "two_groups"
    return p


@pytest.fixture(scope="module")
def expert_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "expert"
    record_expert_bag(path, two_groups(), 4.0, seed=3, frame_rate_hz=0.0, progress=False)
    return path


def test_an_expert_run_has_no_action_or_trajectory_error(expert_bag):
    m = episode_metrics(expert_bag, two_groups(), seed=3)
    assert m["ae"] < 1e-9 and m["te"] < 1e-9          # the applied commands are the expert's
    assert 0.3 < m["amd"] < 3.0 and not m["diverged"]
    assert len(m["group_distance"]) == 121
    # Another seed is another world: the followers are elsewhere.
    assert episode_metrics(expert_bag, two_groups(), seed=4)["te"] > 0.1


def test_a_flocking_expert_run_is_rebuilt_exactly_and_its_whole_swarm_is_group_one(tmp_path):
    """Perception mode in flocking: the metrics rebuild the evaluation's world (graph rule, start
    square); a flocking world has no groups, so AMD is over the whole swarm."""
    from cbc_policy.evaluation import evaluation_world, pair_distances_m
    from cbc_policy.perception_eval import ground_truth_series
    world = evaluation_world("flocking", 4, 2.0)
    record_expert_bag(tmp_path / "flocking", world, 2.0, seed=3, frame_rate_hz=0.0, progress=False)
    m = episode_metrics(tmp_path / "flocking", world, seed=3)
    assert m["ae"] < 1e-9 and m["te"] < 1e-9
    gt = ground_truth_series(tmp_path / "flocking")
    assert m["amd"] == pytest.approx(pair_distances_m(gt["pos"]).mean())        # all 6 pairs of the 4
    from cbc_policy.pipeline import closed_loop_metrics                          # the demo's reading too
    assert closed_loop_metrics(tmp_path / "flocking")["amd_m"] == pytest.approx(m["amd"])
    # the datasets' 6-m square is another world: the same seed starts the robots elsewhere
    assert episode_metrics(tmp_path / "flocking", evaluation_world("flocking", 4, 6.0), seed=3)["te"] > 0.1


def test_a_bag_with_a_lost_step_is_refused(expert_bag, tmp_path):
    copy_ground_truth(expert_bag, tmp_path / "gappy", lambda k: k != 40)
    with pytest.raises(InputError, match="/swarm/ground_truth.*not one message per sim step"):
        episode_metrics(tmp_path / "gappy", two_groups(), seed=3)
    with pytest.raises(InputError, match="bag not found"):
        episode_metrics(tmp_path / "missing", two_groups(), seed=3)


def test_closed_loop_metrics_of_the_demo_read_the_same_truth(expert_bag, tmp_path):
    from cbc_policy.pipeline import closed_loop_metrics
    loop = closed_loop_metrics(expert_bag)
    m = episode_metrics(expert_bag, two_groups(), seed=3)
    assert loop["amd_m"] == pytest.approx(m["amd"]) and loop["group_distance"] == pytest.approx(m["group_distance"])
    assert not loop["collision"] and loop["estimation"]["neighbours"] == 0        # no neighbors topic recorded
    copy_ground_truth(expert_bag, tmp_path / "one_step", lambda k: k == 0)
    with pytest.raises(InputError, match="/swarm/ground_truth.*1 ground-truth messages"):
        closed_loop_metrics(tmp_path / "one_step")


# --- the chain's selection in the loop (perception_eval.selection_counts) ---------------------

def test_message_counts_sorts_every_estimate_the_policy_acts_on():
    from cbc_policy.perception_eval import SelectionRule, message_counts
    rel = np.array([[0.8, 0.0], [0.0, 0.8], [2.0, 1.0]])          # two group mates and a walker
    interacts = np.array([True, True, False])
    est = np.array([[0.82, 0.05], [2.1, 1.0], [4.0, 4.0], [0.79, -0.02]])
    age = np.zeros(4)
    # Every estimate: one true positive, the walker, the phantom far off, and a second
    # estimate of the first mate (also a phantom); the second mate is missed.
    assert message_counts(est, age, rel, interacts, SelectionRule("all", n_max=4)).tolist() == [1, 1, 2, 1]
    # K-nearest keeps the two nearest estimates, both of the first mate.
    assert message_counts(est, age, rel, interacts, SelectionRule("knn", k_nearest=2)).tolist() == [1, 0, 1, 1]
    # The range rule drops the walker and the far phantom; the policy's N_max caps the rest.
    assert message_counts(est, age, rel, interacts, SelectionRule("range", range_m=1.6)).tolist() == [1, 0, 1, 1]
    assert message_counts(est, age, rel, interacts, SelectionRule("all", n_max=1)).tolist() == [1, 0, 0, 1]
    # A stale estimate is not acted on (the controller's estimate_timeout_s).
    stale = np.array([0.0, 0.0, 0.0, 0.6])
    assert message_counts(est, stale, rel, interacts, SelectionRule("all", timeout_s=0.5)).tolist() == [1, 1, 1, 1]
    assert message_counts(np.zeros((0, 2)), np.zeros(0), rel, interacts, SelectionRule()).tolist() == [0, 0, 0, 2]


def test_selection_counts_from_a_bag_of_true_estimates(expert_bag, tmp_path):
    """Robot 1's neighbours written from the truth itself: the counts are the true graph's."""
    from cbc_msgs.msg import Neighbor, NeighborArray
    from cbc_sim.graphs import knn_graph
    from cbc_sim.kinematics import world_to_body
    from cbc_sim.ros_convert import header, stamp_to_ns
    from cbc_policy.perception_eval import SelectionRule, selection_counts, selection_figures, truth_by_stamp
    truth_at = truth_by_stamp(expert_bag)
    reader = open_bag(expert_bag)
    conns = [c for c in reader.connections if c.topic == "/swarm/ground_truth"]
    written, knn_wrong = 0, 0
    with BagWriter(tmp_path / "loop") as out:
        for k, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            out.write_raw(conn.topic, conn.msgtype, t, raw)
            if k % 6:
                continue
            stamp = stamp_to_ns(reader.deserialize(raw, conn.msgtype).header.stamp)
            truth = truth_at[stamp]
            rel = world_to_body(truth["pos"] - truth["pos"][1], truth["yaw"][1])
            msg = NeighborArray(header=header(stamp, "robot_1/base_link"))
            for j in (0, 2, 3, 4):
                n = Neighbor(header=msg.header, track_id=j)
                n.position.x, n.position.y = float(rel[j, 0]), float(rel[j, 1])
                msg.neighbors.append(n)
            out.write_msg("/robot_1/neighbors", t, msg)
            written += 1
            nearest = knn_graph(truth["pos"][None], np.ones((1, 5), bool), 2)[0, 1]
            knn_wrong += int((nearest & ~truth["adj"][1].astype(bool)).sum())
    reader.close()
    every = selection_figures(selection_counts(tmp_path / "loop", truth_at, SelectionRule("all", n_max=4)))
    assert every["messages"] == written > 10
    # Robot 1 interacts with the leader and the other follower, not with the two walkers.
    assert (every["true_positive"], every["wrong_robot"], every["phantom"], every["missed"]) == \
        (2 * written, 2 * written, 0, 0)
    assert every["precision"] == 0.5 and every["recall"] == 1.0
    knn = selection_counts(tmp_path / "loop", truth_at, SelectionRule("knn", k_nearest=2))
    assert (knn["wrong_robot"], knn["true_positive"] + knn["missed"]) == (knn_wrong, 2 * written)
