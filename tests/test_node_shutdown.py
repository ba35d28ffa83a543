"""Every CBC node (cbc_sim.node_runtime.run_nodes) stops on SIGINT wherever it is in its
start-up, and dumps its Python stacks on SIGUSR1 without stopping (what `cbc launch` sends a
node that does not stop, before killing it, so that its log shows where it hung)."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from conftest import executable


@pytest.fixture
def start_estimator(tmp_path):
    """start(name) -> (Popen, log file); whatever is still running at the end is killed."""
    started = []

    def start(name: str):
        log = open(tmp_path / f"{name}.log", "w")
        proc = subprocess.Popen([str(executable("cbc_estimation", "estimator_node")), "--ros-args", "-r",
                                 "__ns:=/robot_1"], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        started.append((proc, log))
        return proc, log

    yield start
    for proc, log in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        log.close()


def stop_within(proc, timeout_s: float) -> bool:
    try:
        proc.wait(timeout_s)
        return True
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
        return False


# From inside the imports (Python's own KeyboardInterrupt) to the node spinning.
@pytest.mark.parametrize("delay_s", [0.3, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0])
def test_sigint_stops_a_node_at_any_moment_of_its_start_up(tmp_path, start_estimator, delay_s):
    proc, log = start_estimator(f"estimator_{delay_s}")
    time.sleep(delay_s)
    os.killpg(proc.pid, signal.SIGINT)
    stopped = stop_within(proc, 5.0)
    log.flush()
    output = (tmp_path / f"estimator_{delay_s}.log").read_text(errors="replace")
    assert stopped, f"SIGINT {delay_s} s after the start did not stop the node within 5 s:\n{output[-3000:]}"
    # A KeyboardInterrupt still inside the imports ends Python's way (-SIGINT); after that, with 0.
    assert proc.returncode in (0, -signal.SIGINT), output[-3000:]


def test_sigusr1_dumps_the_stacks_into_the_log_and_the_node_runs_on(tmp_path, start_estimator):
    proc, log = start_estimator("estimator")
    path = tmp_path / "estimator.log"
    deadline = time.monotonic() + 30
    # SIGUSR1 before the handler exists would kill it: wait for the start-up line first
    while "motion model" not in path.read_text(errors="replace"):
        assert proc.poll() is None and time.monotonic() < deadline, path.read_text(errors="replace")[-3000:]
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGUSR1)
    time.sleep(1.0)
    output = path.read_text(errors="replace")
    assert proc.poll() is None, f"the node stopped on SIGUSR1:\n{output[-3000:]}"
    assert "in run_nodes" in output and "thread 0x" in output, output[-3000:]
    os.killpg(proc.pid, signal.SIGINT)
    assert stop_within(proc, 5.0), "the node did not stop on SIGINT after the stack dumps"
    assert proc.returncode == 0
