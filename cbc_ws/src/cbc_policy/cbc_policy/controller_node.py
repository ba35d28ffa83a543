"""controller_node: the cloned policy as a 30 Hz controller.

A timer on ROS time (so it follows /clock under use_sim_time) acts on the latest
`neighbors` (cbc_msgs/NeighborArray) and publishes `cmd_vel` (geometry_msgs/Twist).
A neighbour whose estimate is older than `estimate_timeout_s` (time since its last
measurement plus the message's age) counts as lost.  With no usable neighbour the
robot does what the expert does alone: it stands still (zero command).  The command
is clamped to `max_speed_mps` and `max_omega_radps`; a neighbours message with NaN or
inf is rejected (logged at most once a second) and never reaches the policy.
`neighbor_rule` range | knn applies a hand-made selection to the estimates (for the
baselines of `cbc policy eval --mode perception`); the default, all, acts on every
neighbour the attention selected.
The policy's neighbour velocity is the estimated relative velocity plus the robot's
own velocity from `odom` (see cbc_policy.policy).

lockstep:=true (with sim_node's lockstep): ticks follow the /clock messages exactly (see
cbc_policy.tick_schedule) and a tick's command waits until the
neighbours of that tick's camera frame and the odometry of that tick's step have arrived (at
most `lockstep_timeout_s` of wall time), so that closed-loop runs do not depend on CPU speed
(the odometry comes on a topic of its own, and a busy node can see the neighbours first).

    ros2 run cbc_policy controller_node --ros-args -r __ns:=/robot_1 -p use_sim_time:=true \\
        -p policy_file:=models/policy_cpu.npz
"""

from __future__ import annotations

import time

import numpy as np
from cbc_msgs.msg import NeighborArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg

from cbc_sim.errors import ConfigError
from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.ros_convert import stamp_to_ns, twist_msg

from .policy import NEIGHBOR_RULES, SelectionRule, act_on_estimates, load_policy
from .tick_schedule import TickSchedule

LOCKSTEP_TIMEOUT_CHECK_S = 0.05    # wall time between checks of a lockstep wait's timeout


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        path = declare(self, "policy_file", "", "cloned policy (.npz from cbc policy train)")
        self.rate_hz = declare(self, "rate_hz", 30.0, "control rate on ROS time, Hz", 1.0, 1000.0)
        self.max_speed = declare(self, "max_speed_mps", 0.2, "speed limit of the robot, m/s", 0.0)
        self.max_omega = declare(self, "max_omega_radps", 1.5, "yaw-rate limit, rad/s", 0.0)
        self.timeout_s = declare(self, "estimate_timeout_s", 0.5, "estimates older than this are lost, s", 0.0)
        self.lockstep = declare(self, "lockstep", False, "wait for the current frame's neighbours before acting")
        self.lockstep_timeout_s = declare(self, "lockstep_timeout_s", 5.0, "wall time to wait in lockstep, s", 0.0)
        # Hand-made selections act here, on the estimates (the attention node then passes every
        # detection: threshold 0); "all" uses whatever the attention selected (CBC).
        self.rule = declare(self, "neighbor_rule", "all", "which estimated neighbours the policy sees: all | "
                            "range (within range_m) | knn (the k_nearest nearest)")
        self.range_m = declare(self, "range_m", 1.6, "radius of the range rule, m", 0.0)
        self.k_nearest = declare(self, "k_nearest", 2, "K of the knn rule", 1)
        if self.rule not in NEIGHBOR_RULES:
            raise ConfigError("neighbor_rule", self.rule, " | ".join(NEIGHBOR_RULES))
        if not path:
            raise ConfigError("policy_file", path, "a policy file; make one with `cbc policy train`")
        self.policy = load_policy(path)
        self.selection = SelectionRule(self.rule, self.range_m, self.k_nearest, self.policy.n_max, self.timeout_s)
        self.pub = self.create_publisher(Twist, "cmd_vel", QoSProfile(depth=10))
        self.create_subscription(NeighborArray, "neighbors", self.on_neighbors, QoSProfile(depth=10))
        self.create_subscription(Odometry, "odom", self.on_odom, QoSProfile(depth=10))
        self.neighbors = None
        self.neighbors_ns = -1
        self.own_velocity = np.zeros(2)
        self.odom_seen = False
        self.odom_ns = -1
        self.pending_ns = None
        self.pending_wall = 0.0
        self.reject_log = Throttle(1.0)
        self.lockstep_log = Throttle(1.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        if self.lockstep:
            # Ticks from the /clock messages themselves instead of a ROS timer (see
            # cbc_policy.tick_schedule); a slow wall-time timer only ends a wait that timed out.
            # (A 2 ms poll of the clock did the same at 18% of a core per controller.)
            self.schedule = TickSchedule(self.rate_hz)
            self.create_subscription(ClockMsg, "/clock", self.on_clock, QoSProfile(depth=10))
            self.create_timer(LOCKSTEP_TIMEOUT_CHECK_S, self.try_publish,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_timer(1.0 / self.rate_hz, self.on_tick)          # ROS time: follows /clock
        self.get_logger().info(f"policy {path} (N_max {self.policy.n_max}), {self.rate_hz:g} Hz, "
                               f"lockstep {self.lockstep}, neighbour rule {self.rule}")

    def on_odom(self, msg: Odometry) -> None:
        v = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
        self.odom_seen = True
        self.odom_ns = stamp_to_ns(msg.header.stamp)
        if np.isfinite(v).all():
            self.own_velocity = v
        if self.lockstep:
            self.try_publish()

    def on_neighbors(self, msg: NeighborArray) -> None:
        values = [c for n in msg.neighbors for c in (n.position.x, n.position.y, n.velocity.x, n.velocity.y,
                                                      n.time_since_update_s)]
        if not np.isfinite(values).all():
            if self.reject_log():
                self.get_logger().warning("rejected a neighbors message with NaN or inf; keeping the previous one")
            return
        self.neighbors = msg
        self.neighbors_ns = stamp_to_ns(msg.header.stamp)
        self.try_publish()

    def on_tick(self) -> None:
        self.pending_ns = self.get_clock().now().nanoseconds
        self.pending_wall = time.monotonic()
        self.try_publish()

    def on_clock(self, msg: ClockMsg) -> None:
        if not self.odom_seen:
            return       # before the sim's first step the clock reads 0 without meaning it
        tick_ns = self.schedule.due(stamp_to_ns(msg.clock))
        if tick_ns is not None:
            if self.pending_ns is not None:
                self.try_publish(force=True)       # the clock moved on: act on what we have
            self.pending_ns = tick_ns
            self.pending_wall = time.monotonic()
        self.try_publish()

    def try_publish(self, force: bool = False) -> None:
        if self.pending_ns is None:
            return
        half_tick_ns = 0.5e9 / self.rate_hz
        missing = [name for name, stamp_ns in (("neighbours", self.neighbors_ns), ("odometry", self.odom_ns))
                   if stamp_ns < self.pending_ns - half_tick_ns]
        if self.lockstep and not force and missing:
            if time.monotonic() - self.pending_wall < self.lockstep_timeout_s:
                return
            if self.lockstep_log():
                self.get_logger().warning(f"lockstep: no {' and no '.join(missing)} for t={self.pending_ns * 1e-9:.3f} s "
                                          f"within {self.lockstep_timeout_s:.1f} s; acting on older ones")
        with Timed(self.stats):
            cmd = self.command(self.pending_ns)
            self.pub.publish(twist_msg(cmd))
        self.pending_ns = None

    def command(self, now_ns: int) -> np.ndarray:
        """Clamped [vx, vy, omega] from the usable neighbours at time now_ns."""
        found = [] if self.neighbors is None else self.neighbors.neighbors
        rel_pos = np.array([(n.position.x, n.position.y) for n in found]).reshape(-1, 2)
        rel_vel = np.array([(n.velocity.x, n.velocity.y) for n in found]).reshape(-1, 2)
        age_s = np.array([n.time_since_update_s for n in found]) + (now_ns - self.neighbors_ns) * 1e-9
        return act_on_estimates(self.policy, self.selection, rel_pos, rel_vel, age_s, self.own_velocity,
                                self.max_speed, self.max_omega)


def main(args=None) -> int:
    return run_nodes([ControllerNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
