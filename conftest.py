"""Shared pytest set-up for every test of the repository (package unit tests and tests/).

* Each test run takes a ROS_DOMAIN_ID of its own (a lock file per domain held for
  the whole run), so two runs on one machine never see each other's topics.
* Tests that start node processes use the `ros_processes` fixture: real OS processes
  started from the colcon install tree, stopped with SIGINT and then killed (whole
  process group) at the end of the test, with their output kept for the report.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent
INSTALL = REPO / "cbc_ws" / "install"
_domain_lock = None     # the open lock file of this run's ROS domain (cbc_sim.ros_domain)


def pytest_configure(config):
    if "CBC_ROOT" not in os.environ or "AMENT_PREFIX_PATH" not in os.environ:
        raise pytest.UsageError("run the tests inside the CBC environment: `make test` "
                                "(or `source env.sh` first, then pytest)")
    global _domain_lock
    from cbc_sim.ros_domain import claim_free_domain
    domain, _domain_lock = claim_free_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    config.stash_domain = os.environ["ROS_DOMAIN_ID"]


def pytest_report_header(config):
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} (claimed for this run), " \
           f"FASTRTPS_DEFAULT_PROFILES_FILE={os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')}"


def executable(package: str, name: str) -> Path:
    """install/<pkg>/lib/<pkg>/<exe>: where `ros2 run <pkg> <exe>` would look."""
    path = INSTALL / package / "lib" / package / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `make setup` to build the workspace")
    return path


def robot_site_env(imports_log: Path) -> dict:
    """The environment for a launch whose robot node processes run as on a robot: they cannot
    import the development set (tests/robot_site/sitecustomize.py), and each appends its
    executable's name and pid to `imports_log`."""
    path = os.pathsep.join(filter(None, [str(REPO / "tests" / "robot_site"), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path, "CBC_TEST_ROBOT_IMPORTS_LOG": str(imports_log)}


def guarded_processes(imports_log: Path) -> dict:
    """{pid: executable} of the robot node processes robot_site guarded (see robot_site_env)."""
    return {line.split()[1]: line.split()[0] for line in imports_log.read_text().splitlines()}


def running_nodes() -> list:
    """PIDs of processes on this run's ROS domain still running an executable of this
    workspace's install tree (every node a launch starts is one): after a clean stop the
    list is empty, whatever other runs on the machine (on their own domains) have running."""
    from cbc_policy.launcher import processes_on_domain
    return [str(p) for p in processes_on_domain(os.environ["ROS_DOMAIN_ID"], re.escape(str(INSTALL)) + r"/.*/lib/")]


class NodeProcess:
    def __init__(self, cmd: list, log_path: Path, env: dict, cwd: Path, stdin=None) -> None:
        """stdin: as Popen's (subprocess.PIPE to write commands to the process)."""
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "w")
        from cbc_sim.node_start import default_sigint      # (the environment is checked first, in pytest_configure)
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env, cwd=cwd, stdin=stdin,
                                     text=stdin is not None, start_new_session=True, preexec_fn=default_sigint)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout_s: float) -> None:
        """Block until `text` appears in the process's output; fail the test (with the
        output) after `timeout_s` or if the process exits first."""
        deadline = time.monotonic() + timeout_s
        while text not in self.output():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"{' '.join(self.cmd[:1])}: no {text!r} within {timeout_s} s; output:\n{self.output()[-3000:]}")
            time.sleep(0.1)

    def interrupt(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGINT)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def children(self) -> list:
        """PIDs whose parent is this process (still alive)."""
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == self.proc.pid:
                out.append(int(stat.parent.name))
        return out

    def kill_group(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            pass
        self._log.close()


@pytest.fixture
def ros_processes(tmp_path, request):
    """Start node executables as real processes: start(pkg, exe, *ros_args, params={})."""
    started = []

    def start(package: str, name: str, params: dict | None = None, ros_args: list | None = None,
              cwd: Path | None = None) -> NodeProcess:
        cmd = [str(executable(package, name)), "--ros-args"]
        for key, value in (params or {}).items():
            cmd += ["-p", f"{key}:={_param_text(value)}"]
        cmd += ros_args or []
        log = tmp_path / f"{name}_{len(started)}.log"
        proc = NodeProcess(cmd, log, dict(os.environ), cwd or tmp_path)
        started.append(proc)
        return proc

    yield start
    failed = request.node.rep_call.failed if hasattr(request.node, "rep_call") else False
    for proc in started:
        proc.interrupt()
    deadline = time.time() + 5
    for proc in started:
        try:
            proc.wait(max(0.1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            pass
        if failed:
            sys.stderr.write(f"\n----- {' '.join(proc.cmd)} -----\n{proc.output()[-3000:]}\n")
        proc.kill_group()


def play_bag_into_nodes(start, bag: Path, nodes: list, topics: list, out: Path,
                        startup_wait_s: float = 3.0) -> tuple:
    """Play `bag` (cbc_sim player_node, half speed) into real nodes started at once with `start`
    (the ros_processes fixture), each (package, executable, params, ros_args), and record their
    output `topics` into `out`; (the stopped node processes, {topic: recorded messages in
    order}).  The player waits until every node has subscribed to every played topic."""
    from cbc_sim.bag import open_bag, read_messages
    rec = start("cbc_sim", "recorder_node", {"out": str(out), "topics": list(topics), "use_sim_time": True})
    procs = [start(package, name, {"use_sim_time": True, **params}, ros_args=ros_args)
             for package, name, params, ros_args in nodes]
    # The player waits for the nodes' subscriptions, not for the recorder to see their
    # publishers: without this wait the first frames' outputs can go unrecorded (CI, stop 19:
    # 107 of 120 recorded, the estimator had published 120).
    for topic in topics:
        rec.wait_for_output(f"publisher(s) on {topic}", timeout_s=60)
    player = start("cbc_sim", "player_node", {"bag": str(bag), "startup_wait_s": startup_wait_s,
                                              "wait_for_subscribers": True, "min_subscribers": len(nodes),
                                              "rate": 0.5})
    assert player.wait(timeout=60) == 0, player.output()
    time.sleep(1.0)
    for proc in (*procs, rec):
        proc.interrupt()
        assert proc.wait(timeout=10) == 0, proc.output()
    reader = open_bag(out)
    try:
        got = {topic: [] for topic in topics}
        for topic, _, m in read_messages(reader, list(topics)):
            got[topic].append(m)
        return procs, got
    finally:
        reader.close()


def play_bag_through(start, bag: Path, package: str, name: str, params: dict, ros_args: list, topic: str,
                     out: Path, startup_wait_s: float = 3.0) -> tuple:
    """play_bag_into_nodes with one node and its one output `topic`: (the stopped node process,
    its recorded messages in order)."""
    procs, got = play_bag_into_nodes(start, bag, [(package, name, params, ros_args)], [topic], out, startup_wait_s)
    return procs[0], got[topic]


def neighbour_tuples(msg) -> list:
    """(track id, x, y, vx, vy) of every neighbour of a NeighborArray, for exact comparisons."""
    return [(n.track_id, n.position.x, n.position.y, n.velocity.x, n.velocity.y) for n in msg.neighbors]


def frames_and_odometry(reader, ns: str) -> tuple:
    """(the `selected` frames of robot namespace `ns` in a bag, each once: a re-sent frame is kept
    at its first copy; {stamp ns: odometry Twist}), the inputs of estimator_replay."""
    from cbc_sim.bag import read_messages
    from cbc_sim.ros_convert import stamp_to_ns
    frames, odometry = [], {}
    for topic, _, m in read_messages(reader, [f"{ns}/odom", f"{ns}/selected"]):
        t_ns = stamp_to_ns(m.header.stamp)
        if topic.endswith("/odom"):
            odometry[t_ns] = m.twist.twist
        elif not frames or stamp_to_ns(frames[-1].header.stamp) != t_ns:
            frames.append(m)
    return frames, odometry


def estimator_replay(frames: list, odometry: dict, settings, odometry_lag_steps: int = 0) -> dict:
    """{frame stamp ns: neighbour_tuples} of `selected` messages replayed in order through a
    Tracker with `settings` (estimator_parameters.EstimatorSettings), each frame with the
    odometry of its own step: the first message of `odometry` ({stamp ns: Twist}) at or after the
    frame's stamp, or odometry_lag_steps messages before that one (what a frame handled before
    its odometry gets)."""
    import numpy as np

    from cbc_estimation.estimator_node import frame_detections
    from cbc_estimation.tracks import Tracker
    from cbc_sim.ros_convert import stamp_to_ns
    tracker = Tracker(settings.params, imm=settings.imm, **settings.tracker_options)
    stamps = np.array(sorted(odometry), np.int64)
    out = {}
    for m in frames:
        t_ns = stamp_to_ns(m.header.stamp)
        k = int(np.searchsorted(stamps, t_ns)) - odometry_lag_steps
        if 0 <= k < len(stamps):
            tw = odometry[int(stamps[k])]
            tracker.set_odometry(np.array([tw.linear.x, tw.linear.y, tw.linear.z]), tw.angular.z)
        tracks = tracker.step(t_ns * 1e-9, frame_detections(m))
        out[t_ns] = [(tr.track_id, *tr.filter.position[:2], *tr.filter.velocity[:2])
                     for tr in tracks if tr.hits >= settings.min_hits]
    return out


def _param_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(f"'{v}'" if isinstance(v, str) else str(v) for v in value) + "]"
    return str(value)


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)
