"""estimator_node: one PLKF per tracked neighbour, from the selected detections.

Subscribes `selected` (cbc_msgs/DetectionArray) and `odom` (nav_msgs/Odometry);
publishes `neighbors` (cbc_msgs/NeighborArray: body-frame relative position and
velocity, 6x6 covariance, attention, time since the last measurement) once per
detection frame, stamped with the frame's stamp, with the tracks that have at least
`min_hits` measurements (tentative tracks of one-off false detections stay internal).
Bad measurements (see cbc_estimation.plkf.check_measurement: NaN/inf, theta outside
(0, pi), a zero or near-vertical bearing) and frames older than the previous one are
rejected, counted and logged at most once a second; no filter state is touched by them.
A detection's own header stamp is its camera frame's capture time (detector_node; zero: the
frame's stamp): its bearing is turned by the robot's rotation since then, and the neighbour is
taken where the relative motion had it then (tracks, step 1; `capture_stamps:=false` takes
every detection at its frame's stamp).
A frame with the previous one's stamp (sim_node's lockstep sends a lost frame again, and
the chain may repeat one it had answered) gets the previous neighbours again: measuring
the same detections twice would shrink the covariances for nothing.
`motion_model:=imm` tracks each neighbour with an IMM of PLKFs (cbc_estimation.imm) instead
of the paper's single PLKF.
The tracker takes out the robot's own motion with the latest odometry.  Odometry and frames come
on two topics, so when the node was busy and both wait, a frame can be handled before the
odometry of its own step.  lockstep:=true (with sim_node's lockstep, as `cbc launch --lockstep`
sets it) holds such a frame until an odometry message stamped at or after it has come (up to
`lockstep_timeout_s` of wall time): in one 30-s five-robot run a single frame handled with the
step before's odometry moved a neighbour's velocity estimate by 0.15 m/s, and the run parted
from an identical one from there (2026-12-24).

    ros2 run cbc_estimation estimator_node --ros-args -r __ns:=/robot_1 -p use_sim_time:=true
"""

from __future__ import annotations

import time

import numpy as np
from cbc_msgs.msg import DetectionArray, Neighbor, NeighborArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile

from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.ros_convert import capture_age_s, stamp_to_ns

from .estimator_parameters import ESTIMATOR_PARAMETERS, estimator_settings
from .tracks import Detection, Tracker


def frame_detections(msg: DetectionArray) -> list[Detection]:
    """The tracker's detections of one `selected` frame (attention 1 where the message has none)."""
    return [Detection(np.array([d.bearing.x, d.bearing.y, d.bearing.z]), float(d.field_angle_rad),
                      float(d.attention) if d.attention >= 0 else 1.0, capture_age_s(msg.header.stamp, d.header.stamp))
            for d in msg.detections]


class EstimatorNode(Node):
    def __init__(self) -> None:
        super().__init__("estimator")
        values = {}
        for p in ESTIMATOR_PARAMETERS:
            values[p.name] = declare(self, p.name, p.default_given(values), p.description, p.lo, p.hi)
        settings = estimator_settings(values)
        self.lockstep = declare(self, "lockstep", False, "sim_node's lockstep: a frame that comes before the "
                                "odometry of its step waits for it")
        self.lockstep_timeout_s = declare(self, "lockstep_timeout_s", 5.0, "lockstep: longest wall-time wait "
                                          "for a frame's odometry, s", 0.0)
        params, self.min_hits, self.frame_id = settings.params, settings.min_hits, settings.frame_id
        self.tracker = Tracker(params, imm=settings.imm, **settings.tracker_options)
        self.pub = self.create_publisher(NeighborArray, "neighbors", QoSProfile(depth=10))
        self.create_subscription(DetectionArray, "selected", self.on_detections, QoSProfile(depth=10))
        self.create_subscription(Odometry, "odom", self.on_odom, QoSProfile(depth=10))
        self.reported_rejections = 0
        self.log_throttle = Throttle(1.0)
        self.reported_gate_misses = 0
        self.gate_miss_throttle = Throttle(5.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        self.last_out: NeighborArray | None = None
        self.repeats = 0
        self.repeat_log = Throttle(5.0)
        self.odom_ns = -1                          # stamp of the latest odometry
        self.held: DetectionArray | None = None    # lockstep: a frame waiting for its odometry
        self.held_wall_s = 0.0
        self.held_log = Throttle(1.0)
        if self.lockstep:
            self.create_timer(0.05, self.release_late, clock=Clock(clock_type=ClockType.STEADY_TIME))
        options = settings.tracker_options
        self.get_logger().info(f"motion model {settings.motion_model}, track timeout {options['timeout_s']} s, "
                               f"gate probability {options['gate_probability']}, min_hits {self.min_hits}, "
                               f"capture stamps {'on' if options['capture_stamps'] else 'off'}, lockstep {self.lockstep}")
        # the measurement model, so that a fitted parameters file (cbc plkf fit-noise) shows in the log
        bias = (f"bias states {params.bias_sigma_mu2:.4g} / {params.bias_sigma_el2:.4g} / "
                f"{params.bias_sigma_omega2:.4g} rad^2, {params.bias_time_s:.4g} s"
                f"{' (considered)' if params.bias_consider else ''}" if params.has_bias else "no bias states")
        self.get_logger().info(f"measurement model: sigma_mu2 {params.sigma_mu2:.4g}, sigma_el2 "
                               f"{params.sigma_el2:.4g}, sigma_omega2 {params.sigma_omega2:.4g} rad^2; {bias}")

    def on_odom(self, msg: Odometry) -> None:
        t = msg.twist.twist
        self.tracker.set_odometry(np.array([t.linear.x, t.linear.y, t.linear.z]), t.angular.z)
        self.odom_ns = stamp_to_ns(msg.header.stamp)
        if self.held is not None and self.odom_ns >= stamp_to_ns(self.held.header.stamp):
            self.process(self.take_held())

    def on_detections(self, msg: DetectionArray) -> None:
        if self.lockstep:
            if self.held is not None:
                if msg.header.stamp == self.held.header.stamp:
                    return                       # sent again while it waits: answered once it is handled
                self.process(self.take_held())   # a newer frame came first: its odometry is not coming
            if self.odom_ns < stamp_to_ns(msg.header.stamp):
                self.held, self.held_wall_s = msg, time.monotonic()
                return
        self.process(msg)

    def take_held(self) -> DetectionArray:
        msg, self.held = self.held, None
        return msg

    def release_late(self) -> None:
        """lockstep: a frame held for longer than lockstep_timeout_s is handled with the latest odometry."""
        if self.held is None or time.monotonic() - self.held_wall_s < self.lockstep_timeout_s:
            return
        if self.held_log():
            self.get_logger().warning(f"lockstep: no odometry for the frame at {stamp_to_ns(self.held.header.stamp) * 1e-9:.3f} s "
                                      f"within {self.lockstep_timeout_s:g} s; tracking it with the latest "
                                      f"({'none' if self.odom_ns < 0 else f'{self.odom_ns * 1e-9:.3f} s'})")
        self.process(self.take_held())

    def process(self, msg: DetectionArray) -> None:
        """Track one frame's detections and publish the neighbours (a repeated frame: the last ones again)."""
        if self.last_out is not None and msg.header.stamp == self.last_out.header.stamp:
            self.repeats += 1
            self.pub.publish(self.last_out)
            if self.repeat_log():
                self.get_logger().info(f"{self.repeats} repeated frame(s) answered with their neighbours again")
            return
        with Timed(self.stats):
            t_ns = stamp_to_ns(msg.header.stamp)
            tracks = self.tracker.step(t_ns * 1e-9, frame_detections(msg))
            out = NeighborArray()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = self.frame_id or msg.header.frame_id
            for tr in (tr for tr in tracks if tr.hits >= self.min_hits):
                p, v, P = tr.filter.position, tr.filter.velocity, tr.filter.covariance
                n = Neighbor()
                n.header = out.header
                n.track_id = tr.track_id
                n.position.x, n.position.y, n.position.z = (float(c) for c in p)
                n.velocity.x, n.velocity.y, n.velocity.z = (float(c) for c in v)
                n.covariance = [float(c) for c in P.reshape(-1)]
                n.attention = float(tr.attention)
                n.time_since_update_s = float(t_ns * 1e-9 - tr.last_update_s)
                out.neighbors.append(n)
            self.pub.publish(out)
            self.last_out = out
        rej = self.tracker.rejections
        if rej.total > self.reported_rejections and self.log_throttle():
            self.get_logger().warning(f"rejected {rej.total - self.reported_rejections} measurement(s) "
                                      f"({rej.total} in all); last: {rej.reasons[-1]}")
            self.reported_rejections = rej.total
        counts = self.tracker.association
        if counts.gate_misses > self.reported_gate_misses and self.gate_miss_throttle():
            # a track's own robot seen outside its gate: Q or R too small for these detections
            self.get_logger().info(f"{counts.gate_misses} detection(s) outside their own track's gate, taken by "
                                   f"that track ({counts.restarts} of them restarted it, same id)")
            self.reported_gate_misses = counts.gate_misses


def main(args=None) -> int:
    return run_nodes([EstimatorNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
