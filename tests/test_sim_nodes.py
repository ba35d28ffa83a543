"""sim_node as a real process: lockstep closed loop is reproducible; the sample bag reads."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

COMMANDER = Path(__file__).resolve().parent / "nodes" / "scripted_commander.py"


def run_lockstep(ros_processes, tmp_path, name: str) -> dict:
    bag = tmp_path / name
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(bag), "topics": ["/swarm/ground_truth"]})
    cmdr = subprocess.Popen([sys.executable, str(COMMANDER), "1,2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        sim = ros_processes("cbc_sim", "sim_node", {
            "scenario": "two_groups", "mode": "closed_loop", "lockstep": True, "render": False,
            # the recorder subscribes once it discovers the sim's publisher: on a loaded 2-core
            # machine that took longer than 3 s (a run missed its first 40 steps)
            "duration_s": 3.0, "startup_wait_s": 6.0, "seed": 5})
        rec.wait_for_output("publisher(s) on /swarm/ground_truth", timeout_s=60)
        assert sim.wait(timeout=90) == 0, sim.output()
        assert "lockstep: no cmd_vel" not in sim.output(), sim.output()
    finally:
        cmdr.send_signal(signal.SIGINT)
        assert cmdr.wait(10) == 0
    time.sleep(0.5)
    rec.interrupt()
    assert rec.wait(timeout=10) == 0, rec.output()
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import stamp_to_ns, swarm_state_arrays
    out = {}
    for _, _, msg in read_messages(open_bag(bag), ["/swarm/ground_truth"]):
        out[stamp_to_ns(msg.header.stamp)] = swarm_state_arrays(msg)["pos"]
    return out


def test_lockstep_closed_loop_is_identical_across_runs(ros_processes, tmp_path):
    a = run_lockstep(ros_processes, tmp_path, "run_a")
    b = run_lockstep(ros_processes, tmp_path, "run_b")
    common = sorted(set(a) & set(b))
    assert len(common) >= 80, f"only {len(common)} common steps recorded"
    for t in common:
        assert np.array_equal(a[t], b[t]), f"runs differ at t={t * 1e-9:.3f} s"
    # The driven followers moved toward their targets (1, 0) and (2, 0): the loop was closed.
    first, last = a[common[0]], a[common[-1]]
    assert np.linalg.norm(last[1] - [1, 0]) < np.linalg.norm(first[1] - [1, 0])


def test_sample_bag_reads_with_anyreader():
    from rosbags.highlevel import AnyReader
    bag = REPO / "bags" / "sample_two_groups"
    assert sum(f.stat().st_size for f in bag.iterdir()) < 20 * 2**20
    with AnyReader([bag]) as reader:        # no extra set-up: definitions are in the bag
        topics = {c.topic: c for c in reader.connections}
        assert {"/swarm/ground_truth", "/robot_0/odom", "/robot_0/expert_cmd",
                "/robot_4/camera_3/image_raw"} <= set(topics)
        conn = topics["/robot_2/camera_1/image_raw"]
        for _, _, raw in reader.messages(connections=[conn]):
            img = reader.deserialize(raw, conn.msgtype)
            assert (img.height, img.width, img.encoding) == (96, 192, "rgb8")
            break
        gt = topics["/swarm/ground_truth"]
        assert gt.msgcount == 601


@pytest.mark.parametrize("resend_s", [0.0, 0.4])
def test_lockstep_sends_a_silent_robots_frames_again(ros_processes, tmp_path, resend_s):
    # No controller answers: the sim waits lockstep_timeout_s per step, and every resend_s of
    # that wait publishes the step's frames again to the silent robots (a frame lost on the
    # way would otherwise stall the step for the whole timeout).
    bag = tmp_path / "frames"
    topic = "/robot_1/camera_0/image_raw"
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(bag), "topics": [topic]})
    sim = ros_processes("cbc_sim", "sim_node", {
        "scenario": "two_groups", "mode": "closed_loop", "lockstep": True, "lockstep_ready_timeout_s": 0.5,
        "lockstep_timeout_s": 2.0, "lockstep_resend_s": resend_s, "duration_s": 0.05, "startup_wait_s": 6.0})
    rec.wait_for_output(f"publisher(s) on {topic}", timeout_s=60)
    assert sim.wait(timeout=90) == 0, sim.output()
    time.sleep(0.5)
    rec.interrupt()
    assert rec.wait(timeout=10) == 0, rec.output()
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import stamp_to_ns
    copies = Counter(stamp_to_ns(msg.header.stamp) for _, _, msg in read_messages(open_bag(bag), [topic]))
    assert len(copies) >= 2, copies
    if resend_s:
        waited = [copies[s] for s in sorted(copies)[:-1]]  # the last step ends the run: no wait
        assert min(waited) >= 3, copies                    # 2 s of waiting, a re-send every 0.4 s
        assert "sent again to robot_1" in sim.output(), sim.output()[-2000:]
    else:
        assert set(copies.values()) == {1}, copies
