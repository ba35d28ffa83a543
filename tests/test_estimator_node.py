"""estimator_node as a real process: a recorded bag of detections becomes tracked neighbours."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cbc_estimation.plkf import PLKFParams
from cbc_estimation.synthetic import noisy_detection
from cbc_sim.bag import BagWriter, open_bag, read_messages
from cbc_sim.kinematics import rotate
from cbc_sim.params import SimParams
from cbc_sim.ros_convert import detection_array_msg, odometry_msg, stamp_to_ns
from cbc_sim.scenarios import make_swarm

OBSERVER = 1


def write_detection_bag(path, seconds=4.0, bad_every=25):
    sim = SimParams()
    sim.scenario.name = "two_groups"
    swarm = make_swarm(sim.validate(), 1, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    truth = {}
    cmd = np.zeros(3)
    with BagWriter(path) as bag:
        for k in range(int(seconds * 30)):
            t_ns = int(round(k * sim.dt_s * 1e9))
            pos, yaw = swarm.pos[0], swarm.yaw[0]
            others = [j for j in range(swarm.n_agents) if j != OBSERVER and np.linalg.norm(pos[j] - pos[OBSERVER]) < 3.0]
            rel = [np.r_[rotate(pos[j] - pos[OBSERVER], -yaw[OBSERVER]), -0.075] for j in others]
            dets = [noisy_detection(p, PLKFParams(), rng) for p in rel]
            bearings = np.array([g for g, _ in dets]).reshape(-1, 3)
            thetas = np.array([th for _, th in dets])
            if k % bad_every == 0 and len(thetas):
                thetas[0] = -0.1                     # a bad measurement: must be rejected
            truth[t_ns] = rel
            bag.write_msg(f"/robot_{OBSERVER}/odom", t_ns,
                          odometry_msg(t_ns, f"robot_{OBSERVER}/base_link", pos[OBSERVER], yaw[OBSERVER], cmd))
            bag.write_msg(f"/robot_{OBSERVER}/selected", t_ns,
                          detection_array_msg(t_ns, f"robot_{OBSERVER}/base_link", np.zeros((len(others), 4)),
                                              np.ones(len(others)), bearings, thetas, np.ones(len(others))))
            c, _ = swarm.expert_command()
            swarm.step(c)
            # odometry as sim_node publishes it: the commanded velocity, the yaw rate measured (disturbance included)
            cmd = np.r_[c[0, OBSERVER, :2], swarm.yaw_rate[0, OBSERVER]]
    return truth


# Odometry and detections come on two topics, so a frame may be handled before its odometry:
# its yaw rate is then a frame late.  The IMM's small Q needs that error in sigma_yaw2 (about
# twice the heading disturbance's 0.09 rad^2/s); without it, it restarted tracks every few frames.
# The third case runs the IMM with measurement-bias states (cbc_estimation.plkf; levels of the
# order cbc bench plkf fits to the detector), as consider states (Schmidt-Kalman): a 9-D state
# inside, the same 6x6 covariance out.
BIAS_STATES = {"bias_sigma_mu2": 1.6e-6, "bias_sigma_el2": 1.4e-6, "bias_sigma_omega2": 4.8e-6, "bias_time_s": 5.7,
               "bias_consider": True}


@pytest.mark.parametrize("motion_model,filter_params", [("plkf", {"sigma_yaw2": 0.0}), ("imm", {"sigma_yaw2": 0.18}),
                                                         ("imm", {"sigma_yaw2": 0.18, **BIAS_STATES})],
                         ids=["plkf", "imm", "imm-bias-states"])
def test_estimator_node_tracks_neighbours_from_a_bag(ros_processes, tmp_path, motion_model, filter_params):
    truth = write_detection_bag(tmp_path / "detections")
    out = tmp_path / "neighbors"
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(out), "topics": [f"/robot_{OBSERVER}/neighbors"]})
    est = ros_processes("cbc_estimation", "estimator_node", {"use_sim_time": True, "motion_model": motion_model,
                                                            **filter_params},
                        ros_args=["-r", f"__ns:=/robot_{OBSERVER}"])
    # The player waits for the estimator's subscription, not for the recorder to see the
    # estimator's publisher: without this wait the first frames' neighbours can go unrecorded
    # (CI, stop 19: 107 of 120 recorded, the estimator had published 120).
    rec.wait_for_output(f"publisher(s) on /robot_{OBSERVER}/neighbors", timeout_s=60)
    player = ros_processes("cbc_sim", "player_node", {"bag": str(tmp_path / "detections"), "startup_wait_s": 3.0,
                                                "wait_for_subscribers": True, "rate": 0.5})
    assert player.wait(timeout=60) == 0, player.output()
    time.sleep(1.0)
    for p in (est, rec):
        p.interrupt()
        assert p.wait(timeout=10) == 0, p.output()
    assert "rejected" in est.output() and "field angle -0.1 rad is not positive" in est.output()
    msgs = [m for _, _, m in read_messages(open_bag(out), [f"/robot_{OBSERVER}/neighbors"])]
    assert len(msgs) >= 0.9 * len(truth)
    errors = []
    for m in msgs:
        rel = truth.get(stamp_to_ns(m.header.stamp))
        if rel is None or not rel:
            continue
        for n in m.neighbors:
            p = np.array([n.position.x, n.position.y, n.position.z])
            errors.append(min(np.linalg.norm(p - r) for r in rel))
            assert len(n.covariance) == 36 and n.time_since_update_s >= 0
    assert errors and np.median(errors) < 0.08
    ids = {n.track_id for m in msgs[-30:] for n in m.neighbors}
    assert len(ids) <= 4        # stable ids: the observer sees at most 4 robots


def test_estimator_node_refuses_bad_motion_parameters(ros_processes):
    bad_model = ros_processes("cbc_estimation", "estimator_node", {"motion_model": "kalman"})
    assert bad_model.wait(timeout=30) == 2
    assert "motion_model" in bad_model.output() and "plkf | imm" in bad_model.output()
    uneven = ros_processes("cbc_estimation", "estimator_node", {"motion_model": "imm", "imm_sigma_p2": [1e-6],
                                                               "imm_sigma_v2": [1e-5, 5e-3]})
    assert uneven.wait(timeout=30) == 2
    assert "imm_sigma_p2" in uneven.output() and "one pair per motion mode" in uneven.output()
    no_time = ros_processes("cbc_estimation", "estimator_node", {"bias_sigma_mu2": 1e-6, "bias_time_s": 0.0})
    assert no_time.wait(timeout=30) == 2
    assert "bias_time_s" in no_time.output()
