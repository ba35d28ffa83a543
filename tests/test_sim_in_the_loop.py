"""The whole chain in closed loop on sim time (issue 8): sim_node + per follower stitcher ->
detector -> attention -> estimator -> controller, launched by `cbc launch`, lockstep,
with the committed cpu-profile models, and free-running cameras: each camera's frames are
captured at their own phase (sim_node camera_delays_s), as on a robot."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from conftest import running_nodes

DURATION_S = 20.0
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
           "--record-topics", "/swarm/ground_truth,/robot_*/cmd_vel,/robot_*/selected",
           "--run-dir", str(tmp_path / "runs"), "--seed", "3"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    logs = sorted((tmp_path / "runs").rglob("*.log"))
    detail = "\n".join(f"--- {p.name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-8:]) for p in logs)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:] + detail
    assert "simulation reached its duration" in proc.stdout
    # Every process has exited: no process of this run is left.
    left = running_nodes()
    assert left == [], f"orphan processes: {left}"
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.params import SimParams
    from cbc_sim.ros_convert import capture_age_s, stamp_to_ns, swarm_state_arrays
    reader = open_bag(bag)
    cmd_times = {1: [], 2: []}
    for topic, t, _ in read_messages(reader, ["/robot_1/cmd_vel", "/robot_2/cmd_vel"]):
        cmd_times[int(topic.split("/")[1][-1])].append(t * 1e-9)
    # each selected detection carries its own camera's capture time: a simulator step less that
    # camera's delay (a box across two neighbouring cameras' seam: the mean of theirs). The
    # frames of one panorama are mostly of one step, but not always: on a loaded machine the
    # stitcher goes on after wait_s with a late camera's previous frame (a fresh-clone run had 2
    # of 2276 detections so, ages 14.58 and 20.83 ms), so the check is of the step grid.
    step_ms = 1e3 * SimParams().dt_s
    n = len(CAMERA_DELAYS_S)
    single = [1e3 * d for d in CAMERA_DELAYS_S]
    seam = [1e3 * (CAMERA_DELAYS_S[k] + CAMERA_DELAYS_S[(k + 1) % n]) / 2 for k in range(n)]

    def on_grid(t_ms, offset_ms, period_ms):
        r = (t_ms + offset_ms) % period_ms
        return min(r, period_ms - r) < 0.002                  # ns stamps, halved for a seam

    ages_ms, off_grid = set(), []
    for _, _, m in read_messages(reader, ["/robot_1/selected", "/robot_2/selected"]):
        if m.header.stamp.sec == 0:
            continue
        for d in m.detections:
            t_ms = stamp_to_ns(d.header.stamp) * 1e-6
            ages_ms.add(round(1e3 * capture_age_s(m.header.stamp, d.header.stamp), 2))
            if not (any(on_grid(t_ms, o, step_ms) for o in single) or any(on_grid(t_ms, o, step_ms / 2) for o in seam)):
                off_grid.append(round(t_ms, 3))
    assert not off_grid, f"capture stamps on no camera's step grid (ms): {off_grid[:10]}"
    assert len(ages_ms) >= 2, ages_ms                          # per camera, not the panorama's stamp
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
