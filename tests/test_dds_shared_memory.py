"""The simulator's frames survive a subscriber that is late, given the segment `cbc launch` gives it.

sim_node publishes every robot's camera frames of a step at once.  Fast DDS carries them through
the publishing process's shared-memory segment and, when the segment is full, takes back the
oldest buffers no subscriber has started to read (cbc_sim/dds_profile.py).  Here a real publisher
process sends one step's frames for a 5-robot swarm (cpu profile) while the subscribing process
is stopped (SIGSTOP), as an overloaded machine's receive thread would be, then let go.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from cbc_sim.camera import load_rig
from cbc_sim.dds_profile import FASTDDS_DEFAULT_SEGMENT_BYTES, PROFILE_ENV_VARS, sim_profile_env, step_frames_bytes
from conftest import NodeProcess

BURST = Path(__file__).resolve().parent / "nodes" / "frame_burst.py"
ROBOTS = 5


def frames_received_after_a_stall(tmp_path: Path, env: dict) -> tuple[set, int]:
    """(topics of the burst's frames the stalled subscriber got, topics published)."""
    rig = load_rig(None, "cpu")
    cam = rig.cameras[0]
    n = ROBOTS * len(rig.cameras)
    sub = NodeProcess([sys.executable, str(BURST), "subscribe", str(n)], tmp_path / "subscriber.log",
                      dict(os.environ), tmp_path)
    pub = NodeProcess([sys.executable, str(BURST), "publish", str(n), str(cam.width_px), str(cam.height_px)],
                      tmp_path / "publisher.log", env, tmp_path, stdin=subprocess.PIPE)

    def command(line: str) -> None:
        pub.proc.stdin.write(line + "\n")
        pub.proc.stdin.flush()

    def got(number: int) -> set:
        return {int(line.split()[1]) for line in sub.output().splitlines()
                if line.startswith("got ") and line.endswith(f" {number}")}

    try:
        pub.wait_for_output("READY", 60)         # every topic has its subscriber
        # Frame 1 on every topic, slowly: every path works before the test starts.
        deadline = time.monotonic() + 30
        while len(got(1)) < n and time.monotonic() < deadline:
            command("warm")
            time.sleep(1.0)
        assert len(got(1)) == n, f"warm-up frames missing: {sorted(set(range(n)) - got(1))}"
        os.kill(sub.pid, signal.SIGSTOP)
        try:
            command("burst")
            pub.wait_for_output("DONE burst", 30)
            time.sleep(0.3)
        finally:
            os.kill(sub.pid, signal.SIGCONT)
        time.sleep(2.0)
        return got(2), n
    finally:
        for proc in (pub, sub):
            proc.interrupt()
        pub.proc.stdin.close()
        for proc in (pub, sub):
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
            proc.kill_group()


def test_the_default_segment_loses_the_oldest_frames_of_a_burst(tmp_path):
    """Why the simulator gets a segment of its own: the project's loopback profile leaves Fast DDS's
    512 KiB, and a 5-robot step (1.1 MB) then loses the frames published first."""
    assert step_frames_bytes(load_rig(None, "cpu"), ROBOTS) > FASTDDS_DEFAULT_SEGMENT_BYTES
    received, n = frames_received_after_a_stall(tmp_path, dict(os.environ))
    lost = sorted(set(range(n)) - received)
    assert lost, "every frame arrived with the default segment: is the sim's own profile still needed?"
    assert lost == list(range(len(lost))), f"lost frames {lost} are not the first ones published"


def test_the_simulators_profile_delivers_every_frame_of_a_burst(tmp_path):
    overrides = sim_profile_env(load_rig(None, "cpu"), ROBOTS, tmp_path, os.environ)
    assert set(overrides) == set(PROFILE_ENV_VARS), "the test environment selects no Fast DDS profile"
    received, n = frames_received_after_a_stall(tmp_path, {**os.environ, **overrides})
    assert received == set(range(n)), f"lost frames {sorted(set(range(n)) - received)}"
