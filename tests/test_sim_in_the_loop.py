"""The whole chain in closed loop on sim time (issue 8): sim_node + per follower stitcher ->
detector -> attention -> estimator -> controller, launched by `cbc launch`, lockstep,
with the committed cpu-profile models, and free-running cameras: each camera's frames are
captured at their own phase (sim_node camera_delays_s), as on a robot."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from conftest import (REPO, estimator_replay, frames_and_odometry, guarded_processes, neighbour_tuples,
                      robot_site_env, running_nodes)

DURATION_S = 15.0
COLLISION_M = 0.3
DIVERGENCE_M = 3.0
CAMERA_DELAYS_S = [0.025, 0.0, 0.0125, 0.00625]


@pytest.mark.slow
def test_three_robots_full_chain_lockstep(tmp_path):
    bag = tmp_path / "run_bag"
    delays = tmp_path / "camera_delays.yaml"
    delays.write_text(f"/**:\n  ros__parameters:\n    camera_delays_s: {CAMERA_DELAYS_S}\n")
    cmd = ["cbc", "launch", "--robots", "3", "--scenario", "two_groups", "--mode", "cloned", "--lockstep",
           "--duration", str(DURATION_S), "--record", str(bag), "--params", f"sim={delays}",
           "--record-topics", "/swarm/ground_truth,/robot_*/cmd_vel,/robot_*/selected,/robot_*/neighbors,/robot_*/odom",
           "--run-dir", str(tmp_path / "runs"), "--seed", "3"]
    # The robots' nodes run as on a robot with ROS from apt and rosdep: the development set
    # cannot be imported in them (tests/robot_site; the simulator and the recorder keep it).
    imports_log = tmp_path / "robot_imports.log"
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=robot_site_env(imports_log))
    logs = sorted((tmp_path / "runs").rglob("*.log"))
    detail = "\n".join(f"--- {p.name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-8:]) for p in logs)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:] + detail
    assert "simulation reached its duration" in proc.stdout
    robot_processes = guarded_processes(imports_log)
    assert sorted(robot_processes.values()) == sorted(2 * ["stitcher_node", "detector_node", "attention_node",
                                                           "estimator_node", "controller_node"]), robot_processes
    # Every process has exited: no process of this run is left.
    left = running_nodes()
    assert left == [], f"orphan processes: {left}"
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import capture_age_s, swarm_state_arrays
    reader = open_bag(bag)
    cmd_times = {1: [], 2: []}
    for topic, t, _ in read_messages(reader, ["/robot_1/cmd_vel", "/robot_2/cmd_vel"]):
        cmd_times[int(topic.split("/")[1][-1])].append(t * 1e-9)
    # each selected detection carries its own camera's capture time: the panorama's newest less
    # that camera's delay (a box across two neighbouring cameras' seam: the mean of theirs). In
    # lockstep every panorama is of one step's frames: the stitcher waits for a late camera
    # instead of taking its previous frame (before it did, a fresh-clone run had 2 of 2276
    # detections with ages 14.58 and 20.83 ms).
    ages_ms = {round(1e3 * capture_age_s(m.header.stamp, d.header.stamp), 2)
               for _, _, m in read_messages(reader, ["/robot_1/selected", "/robot_2/selected"])
               if m.header.stamp.sec > 0 for d in m.detections}
    n = len(CAMERA_DELAYS_S)
    possible = {round(1e3 * d, 2) for d in CAMERA_DELAYS_S} | {
        round(1e3 * (CAMERA_DELAYS_S[k] + CAMERA_DELAYS_S[(k + 1) % n]) / 2, 2) for k in range(n)}
    assert len(ages_ms) >= 2, ages_ms                          # per camera, not the panorama's stamp
    assert ages_ms <= possible, f"capture ages of frames from another step (ms): {sorted(ages_ms - possible)}"
    for robot in (1, 2):
        assert_estimates_are_the_replay_with_each_frames_own_odometry(reader, robot)
    states = [swarm_state_arrays(m)["pos"] for _, _, m in read_messages(reader, ["/swarm/ground_truth"])]
    reader.close()
    for robot, times in cmd_times.items():
        times = np.array(times)
        window = (times >= 2.0) & (times < DURATION_S - 1.0)
        rate = window.sum() / (DURATION_S - 3.0)
        assert abs(rate - 30.0) <= 1.5, f"robot_{robot} controller at {rate:.1f} Hz of sim time"
    pos = np.array(states)
    assert len(pos) >= 0.9 * DURATION_S * 30
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)[:, [0, 0, 1], [1, 2, 2]]
    assert d.min() > COLLISION_M, f"robots came {d.min():.2f} m close"
    assert d.max() < DIVERGENCE_M, f"group I spread to {d.max():.2f} m"


def assert_estimates_are_the_replay_with_each_frames_own_odometry(reader, robot: int) -> None:
    """In lockstep the estimator takes every frame with the odometry of its own step, whatever
    order the two topics' messages came in: its neighbours are, to the last bit, those of the
    recorded frames replayed through a Tracker with that odometry (one frame handled with the
    step before's changed a velocity estimate by 0.15 m/s in a 30-s run, 2026-12-24)."""
    from cbc_estimation.estimator_parameters import estimator_settings
    from cbc_estimation.replay import read_parameter_files
    from cbc_sim.bag import read_messages
    from cbc_sim.ros_convert import stamp_to_ns
    ns = f"/robot_{robot}"
    frames, odometry = frames_and_odometry(reader, ns)
    published = {stamp_to_ns(m.header.stamp): neighbour_tuples(m)
                 for _, _, m in read_messages(reader, [f"{ns}/neighbors"])}
    settings = estimator_settings(read_parameter_files([REPO / "config" / "launch" / "estimator.yaml"]))
    # the frame's stamp is its newest camera's capture, delay 0: the step's own odometry's stamp
    replayed = estimator_replay(frames, odometry, settings)
    compared = [t for t in published if t in replayed]
    assert len(compared) >= 0.9 * len(frames) and len(compared) > 100, (len(compared), len(frames))
    for t in compared:
        assert published[t] == replayed[t], f"{ns} at {t * 1e-9:.4f} s: {published[t]} != {replayed[t]}"
