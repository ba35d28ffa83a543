"""Every CBC node (cbc_sim.node_runtime.run_nodes) stops on SIGINT wherever it is in its
start-up, and dumps its Python stacks on SIGUSR1 without stopping (what `cbc launch` sends a
node that does not stop, before killing it, so that its log shows where it hung)."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

ESTIMATOR = ("cbc_estimation", "estimator_node")
NAMESPACE = ["-r", "__ns:=/robot_1"]


# From inside the imports (Python's own KeyboardInterrupt; from 0.3 s on about, rclpy's C
# extension, where cbc_sim.node_start holds the signal) to the node spinning.
@pytest.mark.parametrize("delay_s", [0.3, 0.4, 0.5, 0.7, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0])
def test_sigint_stops_a_node_at_any_moment_of_its_start_up(ros_processes, delay_s):
    node = ros_processes(*ESTIMATOR, ros_args=NAMESPACE)
    time.sleep(delay_s)
    node.interrupt()
    try:
        node.wait(5.0)
    except subprocess.TimeoutExpired:
        pytest.fail(f"SIGINT {delay_s} s after the start did not stop the node within 5 s:\n{node.output()[-3000:]}")
    # A KeyboardInterrupt still inside the imports ends Python's way (-SIGINT); after that, with 0.
    assert node.proc.returncode in (0, -signal.SIGINT), node.output()[-3000:]


def test_sigusr1_dumps_the_stacks_into_the_log_and_the_node_runs_on(ros_processes):
    node = ros_processes(*ESTIMATOR, ros_args=NAMESPACE)
    # SIGUSR1 before cbc_sim.node_start registers the dump (in Python's own start-up) would
    # kill it: wait for the start-up line, then check that the spinning node dumps and runs on
    node.wait_for_output("motion model", timeout_s=30)
    os.kill(node.pid, signal.SIGUSR1)
    time.sleep(1.0)
    output = node.output()
    assert node.proc.poll() is None, f"the node stopped on SIGUSR1:\n{output[-3000:]}"
    assert "in run_nodes" in output and "thread 0x" in output, output[-3000:]
    node.interrupt()
    assert node.wait(5.0) == 0, node.output()[-3000:]


# A node that stops itself with SIGINT in the middle of its constructor: the signal must wait
# for the constructor's end (rclpy and the nodes import C extensions lazily there, and a
# KeyboardInterrupt inside one's initialisation is an ImportError, exit 1), then stop the node
# the clean way.  Deterministic, unlike a SIGINT timed from outside.  The module enters through
# cbc_sim.node_start as the console scripts do: threads started during the imports (OpenBLAS's)
# then hold the signal too, and only the main thread can take it.
SIGINT_IN_CONSTRUCTOR = """
import os, signal, sys
from rclpy.node import Node
from cbc_sim.node_runtime import run_nodes

class SignalsItself(Node):
    def __init__(self):
        super().__init__("signals_itself")
        os.kill(os.getpid(), signal.SIGINT)
        held = signal.pthread_sigmask(signal.SIG_BLOCK, [])
        print("constructed; held:", sorted(s.name for s in held & {signal.SIGINT, signal.SIGTERM}), flush=True)

    def destroy_node(self):
        print("destroyed", flush=True)
        super().destroy_node()

def main():
    return run_nodes([SignalsItself], ["signals_itself"])
"""


def run_node_module(tmp_path, module: str, source: str, *args: str, env: dict | None = None):
    """Write `source` as tmp_path/<module>.py and run its main() the way a console script does
    (through cbc_sim.node_start); `args` land in sys.argv[1:].  The finished process has its
    wall time in `.seconds` and its stdout and stderr together in `.out`."""
    import sys
    (tmp_path / f"{module}.py").write_text(source)
    enter = f"import sys; sys.path.insert(0, {str(tmp_path)!r}); from cbc_sim.node_start import node_main; " \
            f"sys.exit(node_main({module!r})())"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", enter, *args], capture_output=True, text=True, timeout=60,
                          env=None if env is None else {**os.environ, **env})
    proc.seconds, proc.out = time.monotonic() - t0, proc.stdout + proc.stderr
    return proc


def test_a_sigint_during_construction_waits_for_the_node_then_stops_it_cleanly(tmp_path):
    proc = run_node_module(tmp_path, "signals_itself_node", SIGINT_IN_CONSTRUCTOR)
    out = proc.out
    assert "constructed; held: ['SIGINT', 'SIGTERM']" in proc.stdout, out
    assert "destroyed" in proc.stdout, out      # the node made is destroyed, not dropped
    assert proc.returncode == 0 and "Traceback" not in out, out


# A node whose callback signals the node itself, then keeps running Python code.  A stop
# request must wait for the callback's end (a KeyboardInterrupt raised inside it could land in
# rclpy's own calls: pybind11 then turns it into a RuntimeError, a traceback and exit 1); a
# second signal must still stop a callback that never returns.
SIGNALS_IN_CALLBACK = """
import os, signal, sys, threading, time
from rclpy.node import Node
from cbc_sim.node_runtime import run_nodes

class SignalsInCallback(Node):
    def __init__(self):
        super().__init__("signals_in_callback")
        self.create_timer(0.1, self.tick)

    def tick(self):
        os.kill(os.getpid(), signal.SIGINT)
        if sys.argv[1] == "twice":
            threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
            time.sleep(60)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:      # bytecodes, where a raising handler would land
            pass
        print("callback finished", flush=True)

    def destroy_node(self):
        print("destroyed", flush=True)
        super().destroy_node()

def main():
    return run_nodes([SignalsInCallback], ["signals_in_callback"])
"""


@pytest.mark.parametrize("signals", ["once", "twice"])
def test_a_signal_stops_the_node_between_callbacks_and_a_second_one_interrupts(tmp_path, signals):
    proc = run_node_module(tmp_path, "signals_in_callback_node", SIGNALS_IN_CALLBACK, signals)
    seconds, out = proc.seconds, proc.out
    assert proc.returncode == 0 and "Traceback" not in out, out
    assert "destroyed" in proc.stdout, out
    if signals == "once":
        assert proc.stdout.index("callback finished") < proc.stdout.index("destroyed"), out
        assert proc.stdout.count("callback finished") == 1, out      # no callback after the stop
    else:
        assert "callback finished" not in proc.stdout and seconds < 30, out      # not the 60 s sleep


# A node that stops itself with SIGINT once it spins, then hangs in destroy_node inside C code
# that holds the GIL (ctypes.PyDLL keeps it, as rclpy does while Fast DDS deadlocks): only a
# watchdog that needs no Python thread can end that process.
HANGS_IN_DESTROY = """
import ctypes, os, signal, sys
from rclpy.node import Node
from cbc_sim.node_runtime import run_nodes

class HangsInDestroy(Node):
    def __init__(self):
        super().__init__("hangs_in_destroy")
        self.create_timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT))

    def close_files(self):
        print("files closed", flush=True)

    def destroy_node(self):
        print("destroying", flush=True)
        if sys.argv[1] == "hang":
            ctypes.PyDLL(None).sleep(60)
        super().destroy_node()

def main():
    return run_nodes([HangsInDestroy], ["hangs_in_destroy"])
"""


@pytest.mark.parametrize("mode", ["hang", "clean"])
def test_a_node_hung_in_its_teardown_exits_1_after_the_watchdog_with_its_files_closed(tmp_path, mode):
    from cbc_sim.node_runtime import TEARDOWN_WATCHDOG_S
    proc = run_node_module(tmp_path, "hangs_in_destroy_node", HANGS_IN_DESTROY, mode)
    seconds, out = proc.seconds, proc.out
    assert proc.stdout.index("files closed") < proc.stdout.index("destroying"), out
    if mode == "clean":
        assert proc.returncode == 0 and "Timeout" not in out, out
    else:
        assert proc.returncode == 1, out
        assert "Timeout" in proc.stderr and "in destroy_node" in proc.stderr and "in teardown" in proc.stderr, out
        assert seconds < TEARDOWN_WATCHDOG_S + 30, out      # not the 60 s of the hang


def test_the_teardown_watchdog_is_set_from_the_environment_and_a_bad_value_is_refused(tmp_path, monkeypatch):
    from cbc_sim.errors import ConfigError
    from cbc_sim.node_runtime import TEARDOWN_WATCHDOG_S, teardown_watchdog_s
    for value, seconds in (("", TEARDOWN_WATCHDOG_S), ("2.5", 2.5), ("0", 0.0)):
        monkeypatch.setenv("CBC_TEARDOWN_WATCHDOG_S", value)
        assert teardown_watchdog_s() == seconds
    for value in ("-1", "soon", "nan", "inf"):
        monkeypatch.setenv("CBC_TEARDOWN_WATCHDOG_S", value)
        with pytest.raises(ConfigError, match="CBC_TEARDOWN_WATCHDOG_S"):
            teardown_watchdog_s()
    # A node refuses it before it starts: exit 2 and the variable named, no traceback.
    proc = run_node_module(tmp_path, "hangs_in_destroy_node", HANGS_IN_DESTROY, "clean",
                           env={"CBC_TEARDOWN_WATCHDOG_S": "soon"})
    out = proc.out
    assert proc.returncode == 2 and "CBC_TEARDOWN_WATCHDOG_S" in proc.stderr and "Traceback" not in out, out
    assert "destroying" not in proc.stdout, out      # no node was made
