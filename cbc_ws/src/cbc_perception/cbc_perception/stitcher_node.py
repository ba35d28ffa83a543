"""stitcher_node: four camera frames -> `panorama` and `attention_input` (sensor_msgs/Image, rgb8).

With each panorama it publishes `panorama_stamps` (cbc_msgs/CameraStamps, stamped like the
panorama): the stamp of every camera frame the panorama was made of, published before the
images, so that the detector can stamp each detection with its own camera's capture time.

Subscribes the four cameras named in the camera YAML (`camera_<k>/image_raw`, relative
to the robot's namespace, sensor-data QoS).  A panorama of the cameras' latest frames is
published, with the newest frame's stamp, as soon as every camera has a frame newer than the
last panorama; if a camera is late, after `wait_s` the latest frames are used as long as none
is older than `max_frame_age_s`, otherwise nothing is published and a warning names the
missing camera (at most once a second): frame_sync.FrameSync.  Frames of the wrong size or
encoding are dropped with one log line a second.

lockstep:=true (with sim_node's lockstep, as `cbc launch --lockstep` sets it): a late camera is
waited for up to `lockstep_timeout_s` instead of `wait_s`.  The simulator sends every camera's
frame of a step at once and steps only when the robots answered, so a camera is late only
because the machine is busy (or its frame was lost, and the simulator sends it again after its
`lockstep_resend_s`); with the short `wait_s` such a panorama took that camera's previous frame,
and a closed-loop result depended on CPU speed (2 of 2276 detections in a 20-s three-robot run
on 2 cores, 2026-12-23).

    ros2 run cbc_perception stitcher_node --ros-args -r __ns:=/robot_1 -p use_sim_time:=true
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from cbc_msgs.msg import CameraStamps
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image

from cbc_sim.camera import load_rig
from cbc_sim.errors import InputError
from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.ros_convert import camera_stamps_msg, image_array, image_msg, stamp_to_ns

from .frame_sync import FrameSync
from .stitch import Stitcher


class StitcherNode(Node):
    def __init__(self) -> None:
        super().__init__("stitcher")
        camera_file = declare(self, "camera_file", "", "camera YAML; empty = cbc_sim's config/cameras.yaml")
        profile = declare(self, "camera_profile", "cpu", "profile of the camera YAML (cpu | paper)")
        max_age_s = declare(self, "max_frame_age_s", 0.2, "reuse a camera's last frame up to this age, s", 0.0)
        wait_s = declare(self, "wait_s", 0.05, "wall time to wait for a late camera before stitching, s", 0.0)
        lockstep = declare(self, "lockstep", False, "sim_node's lockstep: wait for every camera's frame of a "
                           "step, up to lockstep_timeout_s instead of wait_s")
        lockstep_timeout_s = declare(self, "lockstep_timeout_s", 5.0, "lockstep: wall time to wait for a late "
                                     "camera (beyond sim_node's lockstep_resend_s, so a lost frame's resend comes "
                                     "in time), s", 0.0)
        if lockstep:
            wait_s = lockstep_timeout_s
        self.frame_id = declare(self, "frame_id", "", "frame of the outputs; empty = <namespace>/base_link")
        self.rig = load_rig(camera_file or None, profile)
        self.stitcher = Stitcher(self.rig)
        ns = self.get_namespace().strip("/")
        self.frame_id = self.frame_id or (f"{ns}/base_link" if ns else "base_link")
        self.frames = [None] * len(self.rig.cameras)
        self.sync = FrameSync(len(self.rig.cameras), wait_s, max_age_s)
        self.pano_pub = self.create_publisher(Image, "panorama", qos_profile_sensor_data)
        self.att_pub = self.create_publisher(Image, "attention_input", qos_profile_sensor_data)
        self.stamps_pub = self.create_publisher(CameraStamps, "panorama_stamps", QoSProfile(depth=10))
        for k, cam in enumerate(self.rig.cameras):
            self.create_subscription(Image, cam.topic, lambda m, k=k: self.on_frame(k, m), qos_profile_sensor_data)
        self.bad_log, self.missing_log = Throttle(1.0), Throttle(1.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        self.create_timer(0.01, self.check_late, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"{len(self.rig.cameras)} cameras ({', '.join(c.topic for c in self.rig.cameras)}), "
                               f"profile {profile}, panorama {self.rig.panorama.width_px}x"
                               f"{self.rig.panorama.height_px} px in {self.frame_id}, wait {wait_s:g} s"
                               f"{' (lockstep)' if lockstep else ''}, frames up to {max_age_s:g} s old")

    def on_frame(self, k: int, msg: Image) -> None:
        cam = self.rig.cameras[k]
        try:
            arr = image_array(msg, (cam.height_px, cam.width_px), "rgb8")
        except InputError as exc:
            if self.bad_log():
                self.get_logger().warning(f"{cam.topic}: dropped a frame: {exc.problem}")
            return
        self.frames[k] = arr
        stamp_ns = self.sync.add(k, stamp_to_ns(msg.header.stamp), time.monotonic())
        if stamp_ns is not None:
            self.publish(stamp_ns)

    def check_late(self) -> None:
        stamp_ns, behind = self.sync.check_late(time.monotonic())
        if behind and self.missing_log():
            names = ", ".join(self.rig.cameras[k].topic for k in behind)
            self.get_logger().warning(f"no recent frame from {names}; not publishing")
        if stamp_ns is not None:
            self.publish(stamp_ns)

    def publish(self, stamp_ns: int) -> None:
        with Timed(self.stats):
            pano, att = self.stitcher.stitch(self.frames)
            self.stamps_pub.publish(camera_stamps_msg(stamp_ns, self.frame_id, self.sync.stamps_ns))
            self.pano_pub.publish(image_msg(pano, stamp_ns, self.frame_id))
            self.att_pub.publish(image_msg(att, stamp_ns, self.frame_id))


def main(args=None) -> int:
    return run_nodes([StitcherNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
