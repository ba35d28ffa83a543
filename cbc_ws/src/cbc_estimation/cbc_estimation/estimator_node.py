"""estimator_node: one PLKF per tracked neighbour, from the selected detections.

Subscribes `selected` (cbc_msgs/DetectionArray) and `odom` (nav_msgs/Odometry);
publishes `neighbors` (cbc_msgs/NeighborArray: body-frame relative position and
velocity, 6x6 covariance, attention, time since the last measurement) once per
detection frame, stamped with the frame's stamp, with the tracks that have at least
`min_hits` measurements (tentative tracks of one-off false detections stay internal).
Bad measurements (see cbc_estimation.plkf.check_measurement: NaN/inf, theta outside
(0, pi), a zero or near-vertical bearing) and frames older than the previous one are
rejected, counted and logged at most once a second; no filter state is touched by them.
`motion_model:=imm` tracks each neighbour with an IMM of PLKFs (cbc_estimation.imm) instead
of the paper's single PLKF.

    ros2 run cbc_estimation estimator_node --ros-args -r __ns:=/robot_1 -p use_sim_time:=true
"""

from __future__ import annotations

import numpy as np
from cbc_msgs.msg import DetectionArray, Neighbor, NeighborArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile

from cbc_sim.errors import ConfigError
from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.ros_convert import stamp_to_ns

from .imm import DEFAULT_MODES, IMMParams
from .plkf import PLKFParams
from .tracks import DEFAULT_GATE_PROBABILITY, Detection, Tracker


MOTION_MODELS = ("plkf", "imm")


class EstimatorNode(Node):
    def __init__(self) -> None:
        super().__init__("estimator")
        d = PLKFParams()
        params = PLKFParams(
            sigma_p2=declare(self, "sigma_p2", d.sigma_p2, "position process noise density, m^2/s", 0.0),
            sigma_v2=declare(self, "sigma_v2", d.sigma_v2, "velocity process noise density, m^2/s^3", 0.0),
            sigma_mu2=declare(self, "sigma_mu2", d.sigma_mu2, "bearing noise variance, rad^2", 0.0),
            sigma_omega2=declare(self, "sigma_omega2", d.sigma_omega2, "field-angle noise variance, rad^2", 0.0),
            diameter_m=declare(self, "diameter_m", d.diameter_m, "physical diameter of a neighbour, m", 0.0),
            sigma_v0=declare(self, "sigma_v0", d.sigma_v0, "initial velocity std of a new track, m/s", 0.0),
            sigma_yaw2=declare(self, "sigma_yaw2", d.sigma_yaw2, "odometry yaw-rate error density, rad^2/s "
                               "(0: exact; the IMM needs it when odometry can arrive a frame late)", 0.0),
            sigma_el2=declare(self, "sigma_el2", d.sigma_el2, "vertical (elevation) bearing noise variance, rad^2 "
                              "(0: sigma_mu2, the paper's isotropic R)", 0.0),
            bias_sigma_mu2=declare(self, "bias_sigma_mu2", d.bias_sigma_mu2, "variance of the bearing errors' "
                                   "slowly varying part, rad^2 (all bias_sigma_* 0: no bias states, the paper's "
                                   "filter; cbc_estimation.plkf)", 0.0),
            bias_sigma_el2=declare(self, "bias_sigma_el2", d.bias_sigma_el2, "the same for the elevation, rad^2 "
                                   "(0: bias_sigma_mu2)", 0.0),
            bias_sigma_omega2=declare(self, "bias_sigma_omega2", d.bias_sigma_omega2, "the same for the field "
                                      "angle, rad^2", 0.0),
            bias_time_s=declare(self, "bias_time_s", d.bias_time_s, "correlation time of the measurement bias "
                                "(Gauss-Markov), s", 0.0),
            bias_consider=declare(self, "bias_consider", d.bias_consider, "true: the bias states are consider "
                                  "states (Schmidt-Kalman: their covariance is carried, their estimate stays 0)"))
        timeout = declare(self, "track_timeout_s", 1.0, "delete a track not measured for this long, s", 0.0)
        gate = declare(self, "gate_probability", DEFAULT_GATE_PROBABILITY, "chi-square(3) gate of the association",
                       0.5, 0.99999)
        self.min_hits = declare(self, "min_hits", 3, "publish a track once it has this many measurements "
                                "(a false detection seldom repeats)", 1, 1000)
        merge = declare(self, "merge_distance_m", params.diameter_m, "tracks closer than this follow one "
                        "robot and are merged, m (default: diameter_m; 0 = never)", 0.0, 5.0)
        self.frame_id = declare(self, "frame_id", "", "frame of the output; empty = the detections' frame")
        model = declare(self, "motion_model", "plkf", "plkf: one PLKF per track with sigma_p2, sigma_v2 (the "
                        "paper's); imm: an IMM of PLKFs, one per (imm_sigma_p2, imm_sigma_v2) motion mode")
        imm_p2 = declare(self, "imm_sigma_p2", [m.sigma_p2 for m in DEFAULT_MODES],
                         "imm: position process noise density of each motion mode, m^2/s")
        imm_v2 = declare(self, "imm_sigma_v2", [m.sigma_v2 for m in DEFAULT_MODES],
                         "imm: velocity process noise density of each motion mode, m^2/s^3")
        imm_rate = declare(self, "imm_switch_rate_hz", IMMParams().switch_rate_hz,
                           "imm: rate at which a neighbour leaves its motion mode, 1/s", 0.0)
        if model not in MOTION_MODELS:
            raise ConfigError("motion_model", model, " | ".join(MOTION_MODELS))
        imm = IMMParams.from_lists(imm_p2, imm_v2, imm_rate) if model == "imm" else None
        self.tracker = Tracker(params, timeout_s=timeout, gate_probability=gate, merge_distance_m=merge, imm=imm)
        self.pub = self.create_publisher(NeighborArray, "neighbors", QoSProfile(depth=10))
        self.create_subscription(DetectionArray, "selected", self.on_detections, QoSProfile(depth=10))
        self.create_subscription(Odometry, "odom", self.on_odom, QoSProfile(depth=10))
        self.reported_rejections = 0
        self.log_throttle = Throttle(1.0)
        self.reported_gate_misses = 0
        self.gate_miss_throttle = Throttle(5.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        self.get_logger().info(f"motion model {model}, track timeout {timeout} s, gate probability {gate}, "
                               f"min_hits {self.min_hits}")
        # the measurement model, so that a fitted parameters file (cbc plkf fit-noise) shows in the log
        bias = (f"bias states {params.bias_sigma_mu2:.4g} / {params.bias_sigma_el2:.4g} / "
                f"{params.bias_sigma_omega2:.4g} rad^2, {params.bias_time_s:.4g} s"
                f"{' (considered)' if params.bias_consider else ''}" if params.has_bias else "no bias states")
        self.get_logger().info(f"measurement model: sigma_mu2 {params.sigma_mu2:.4g}, sigma_el2 "
                               f"{params.sigma_el2:.4g}, sigma_omega2 {params.sigma_omega2:.4g} rad^2; {bias}")

    def on_odom(self, msg: Odometry) -> None:
        t = msg.twist.twist
        self.tracker.set_odometry(np.array([t.linear.x, t.linear.y, t.linear.z]), t.angular.z)

    def on_detections(self, msg: DetectionArray) -> None:
        with Timed(self.stats):
            dets = [Detection(np.array([d.bearing.x, d.bearing.y, d.bearing.z]), float(d.field_angle_rad),
                              float(d.attention) if d.attention >= 0 else 1.0) for d in msg.detections]
            t_ns = stamp_to_ns(msg.header.stamp)
            tracks = self.tracker.step(t_ns * 1e-9, dets)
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
