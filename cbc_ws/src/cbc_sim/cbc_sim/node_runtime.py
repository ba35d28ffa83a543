"""What every CBC node shares: declared parameters, a clean main loop, compute statistics,
and log throttling.  Imported by node modules only (it imports rclpy).
"""

from __future__ import annotations

import faulthandler
import math
import os
import signal
import sys
import time
from collections import deque

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .errors import CbcError, ConfigError
from .node_start import signals_held


def declare(node: Node, name: str, default, description: str, lo=None, hi=None, read_only: bool = True):
    """Declare a parameter with a descriptor (and a range for numbers); return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if lo is not None or hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**31),
                                               to_value=int(hi if hi is not None else 2**31 - 1), step=0)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo if lo is not None else -1e300),
                                                            to_value=float(hi if hi is not None else 1e300),
                                                            step=0.0)]
    return node.declare_parameter(name, default, desc).value


class ComputeStats:
    """Compute time per callback (ms) and CPU share of the process over a window."""

    def __init__(self, window: int = 300) -> None:
        self.samples_ms = deque(maxlen=window)
        self.count = 0
        self._cpu0 = time.process_time()
        self._wall0 = time.monotonic()

    def add(self, ms: float) -> None:
        self.samples_ms.append(ms)
        self.count += 1

    def summary(self) -> dict:
        arr = np.asarray(self.samples_ms, float)
        wall = max(time.monotonic() - self._wall0, 1e-9)
        return {
            "count": self.count,
            "median_ms": float(np.median(arr)) if arr.size else float("nan"),
            "p95_ms": float(np.percentile(arr, 95)) if arr.size else float("nan"),
            "cpu_share": (time.process_time() - self._cpu0) / wall,
        }


class Timed:
    """Context manager adding the elapsed wall time of a block to a ComputeStats."""

    def __init__(self, stats: ComputeStats) -> None:
        self.stats = stats

    def __enter__(self):
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.stats.add((time.perf_counter() - self._t0) * 1e3)


class Throttle:
    """True at most once per `period_s` (wall clock): for 'log at most once a second'."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._last = -1e18
        self.suppressed = 0

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            return True
        self.suppressed += 1
        return False


def publish_stats(node: Node, publisher, stats: ComputeStats) -> None:
    from cbc_msgs.msg import NodeStats
    s = stats.summary()
    msg = NodeStats()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.node_name = node.get_fully_qualified_name()
    msg.count = s["count"]
    msg.compute_median_ms = s["median_ms"]
    msg.compute_p95_ms = s["p95_ms"]
    msg.cpu_share = s["cpu_share"]
    publisher.publish(msg)


def add_stats_reporting(node: Node, stats: ComputeStats, period_s: float = 2.0) -> None:
    """Publish `node_stats` (cbc_msgs/NodeStats) every period (wall clock) and log at exit."""
    from cbc_msgs.msg import NodeStats
    from rclpy.clock import Clock, ClockType
    pub = node.create_publisher(NodeStats, "node_stats", 10)
    node.create_timer(period_s, lambda: publish_stats(node, pub, stats), clock=Clock(clock_type=ClockType.STEADY_TIME))
    node._cbc_stats = stats


class StopRequest:
    """SIGINT and SIGTERM ask the main loop to stop: the first sets `requested`, which the loop
    reads between callbacks; a second one raises KeyboardInterrupt wherever the main thread is
    (a callback that never returns can still be stopped from the keyboard).

    Why not raise at the first signal: Python runs a signal handler between any two bytecodes,
    so a KeyboardInterrupt lands inside whatever runs, a callback half done or rclpy's own
    Python code.  Inside `take_message`'s argument conversion pybind11 turns it into
    "RuntimeError: Unable to convert call argument '0' to Python object", a traceback and
    exit 1 for a clean stop (5 of 120 node stops of 12 busy nodes stopped together,
    2026-12-24)."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def install(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self)

    @staticmethod
    def ignore_from_now() -> None:
        """During the teardown: a further signal must not cut a bag's closing short (the
        teardown watchdog ends a teardown that hangs; SIGKILL still works)."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


# How long the middleware teardown (destroying the nodes' entities, then the context) may take
# before the process gives up on it: below `cbc launch`'s 5 s between SIGINT and SIGKILL.
# CBC_TEARDOWN_WATCHDOG_S=0 turns it off (CBC_LAUNCH_GDB=1 does, so that gdb sees a hung node).
TEARDOWN_WATCHDOG_S = 4.0


def teardown_watchdog_s() -> float:
    value = os.environ.get("CBC_TEARDOWN_WATCHDOG_S", "")
    try:
        seconds = float(value) if value else TEARDOWN_WATCHDOG_S
    except ValueError:
        seconds = -1.0
    if not 0 <= seconds < math.inf:      # inf would overflow faulthandler's timer at teardown
        raise ConfigError("CBC_TEARDOWN_WATCHDOG_S (environment)", value, "finite seconds >= 0 (0 = no watchdog)")
    return seconds


def teardown(nodes: list, watchdog_s: float = TEARDOWN_WATCHDOG_S) -> None:
    """Close each node's files, then destroy the nodes and shut rclpy down under a watchdog.

    Why the watchdog: Fast DDS 2.14 (the Jazzy wheels') can deadlock while entities are
    destroyed.  A discovery thread that removes a remote writer (another process stopping)
    holds the PDP mutex and waits for the event thread; the event thread waits for that mutex
    in its participant-liveliness check; and destroying a reader or writer waits for the event
    thread too (native stacks of a stuck estimator and attention node, 2026-12-24;
    eProsima/Fast-DDS#6502, open).  In a second pattern the participant's own deletion
    busy-waits in `set_listener` for a discovery callback that waits for a lock (an attention
    node, a detector).  About one node stop in 300 hung so in launches of the full chain
    (docs/running.md), and a node started by `ros2 run` would then never exit.

    faulthandler's watchdog is a C thread that needs no GIL (the main thread holds it, blocked
    in the middleware): after `watchdog_s` it writes every thread's Python stack to stderr (the
    node's log) and exits with status 1.  Files come first and outside the watchdog
    (`close_files`: a recorder's bag), so that its exit never loses data."""
    for node in nodes:
        close_files = getattr(node, "close_files", None)
        if close_files is not None:
            close_files()
    if watchdog_s > 0:
        faulthandler.dump_traceback_later(watchdog_s, exit=True)
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown()
    faulthandler.cancel_dump_traceback_later()


def run_nodes(factories, args=None) -> int:
    """Create the nodes, spin them in one executor until shutdown or until a node sets
    `finished`, then destroy them and shut down cleanly.  Returns the exit code."""
    # rclpy's own signal handler shuts the context down at once, so a callback that is
    # publishing at that moment dies with "context is invalid".  Instead SIGINT and
    # SIGTERM set a stop request that the loop below reads between callbacks (StopRequest),
    # and we shut down in order.  The handlers come before rclpy.init and the init is inside
    # the try: a signal that lands while the context starts still ends in the clean shutdown.
    stop = StopRequest()
    stop.install()
    # `kill -USR1 PID` writes every thread's Python stack to stderr (the node's log): how a
    # node that hangs shows where (cbc launch sends it before killing one that does not stop).
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    nodes, code, watchdog_s = [], 0, TEARDOWN_WATCHDOG_S
    try:
        watchdog_s = teardown_watchdog_s()
        # Held while rclpy starts and the nodes are made, as during the imports (node_start):
        # rclpy and the nodes import message packages and onnxruntime lazily, and a SIGINT
        # inside a C extension's initialisation is an ImportError (exit 1), not a stop.  One
        # that came meanwhile is delivered as the hold ends and stops the loop before its
        # first callback.  (Seen: a detector stopped 1.8 s after its start exited 1.)
        with signals_held():
            rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
            executor = SingleThreadedExecutor()
            for make in factories:
                node = make()
                nodes.append(node)
                executor.add_node(node)
        while rclpy.ok() and not stop.requested and not any(getattr(n, "finished", False) for n in nodes):
            executor.spin_once(timeout_sec=0.1)
        code = max([int(getattr(n, "exit_code", 0)) for n in nodes] + [0])
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except CbcError as exc:
        sys.stderr.write(f"[{os.path.basename(sys.argv[0])}] error: {exc}\n")
        code = 2
    finally:
        stop.ignore_from_now()
        for node in nodes:
            stats = getattr(node, "_cbc_stats", None)
            if stats is not None and stats.count:
                s = stats.summary()
                # A logger outside the node: the node's rosout publisher may be gone already.
                rclpy.logging.get_logger(f"cbc.{node.get_name()}").info(f"compute per callback: median {s['median_ms']:.2f} ms, "
                                       f"p95 {s['p95_ms']:.2f} ms over {s['count']} calls, "
                                       f"cpu share {s['cpu_share']:.2f}")
        teardown(nodes, watchdog_s)
    return code
