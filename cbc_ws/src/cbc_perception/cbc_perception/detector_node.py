"""detector_node: robots in the `panorama` -> `detections` (cbc_msgs/DetectionArray).

Runs the exported detector with onnxruntime; every detection carries its box (panorama
pixels), score, unit bearing and field angle (see cbc_perception.detector).  One
DetectionArray per panorama, stamped like it (empty when no robot is seen).

Each detection's own header stamp is the capture time of the camera frame its box lies in (the
middle of two cameras' times for a box across their seam: stitch.box_capture_stamps_ns), from
the stitcher's `panorama_stamps` (cbc_msgs/CameraStamps; each panorama waits for its stamps):
free-running cameras' frames in one panorama are up to a frame period apart, and the estimator
turns each bearing by the robot's rotation since its own capture time.  `camera_stamps:=false`
gives every detection the panorama's stamp and needs no `panorama_stamps` (a bag or a stitcher
without them).  A box across two frames captured more than `width_max_capture_gap_s` apart takes
its field angle from its height, as a box a nearer robot may cut does; every other box whose
height the cameras see whole takes the mean of its width's and its height's field angles, the
height weighted as the model's calibration says (`field_angle_height_weight`, detector.HeightCue).

    ros2 run cbc_perception detector_node --ros-args -r __ns:=/robot_1 -p model:=models/detector_cpu.onnx
"""

from __future__ import annotations

import numpy as np
from cbc_msgs.msg import CameraStamps, DetectionArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image

from cbc_sim.camera import load_rig
from cbc_sim.errors import ConfigError, InputError
from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.params import RobotParams
from cbc_sim.ros_convert import detection_array_msg, image_array, stamp_to_ns

from .detector import FRAGMENT_ASPECT, PARTLY_HIDDEN_GAP, WIDTH_MAX_CAPTURE_GAP_S, panorama_measurements
from .detector_cli import OnnxDetector
from .stamp_pairs import StampPairs
from .stitch import CameraCaptures


class DetectorNode(Node):
    def __init__(self) -> None:
        super().__init__("detector")
        model = declare(self, "model", "", "detector.onnx (cbc detector train)")
        threads = declare(self, "threads", 1, "onnxruntime intra-op threads", 1, 64)
        camera_file = declare(self, "camera_file", "", "camera YAML; empty = cbc_sim's config/cameras.yaml")
        profile = declare(self, "camera_profile", "cpu", "profile of the camera YAML (cpu | paper)")
        score = declare(self, "score_threshold", -1.0, "minimum detection score; < 0 = the model's own", -1.0, 1.0)
        self.fragment_aspect = declare(self, "fragment_aspect", FRAGMENT_ASPECT,
                                       "width / height under which a box beside another one (or cut by the panorama "
                                       "edge) is a piece of a robot and dropped; 0 keeps every box", 0.0, 10.0)
        robot = RobotParams()
        use_height = declare(self, "partly_hidden_from_height", True,
                             "a box beside a wider one (a robot a nearer one may cut) takes its field angle from "
                             "its height, not its width, and its centre moves by half the hidden angle towards "
                             "the wider box (cbc_perception.detector.height_cue_measurements)")
        gap = declare(self, "partly_hidden_gap", PARTLY_HIDDEN_GAP,
                      "a box whose angular extent ends this many of its half-widths or closer to a wider box's "
                      "is taken as cut", 0.0, 10.0)
        seam_gap = declare(self, "width_max_capture_gap_s", WIDTH_MAX_CAPTURE_GAP_S,
                           "a box whose two sides lie in camera frames captured further apart than this (s; "
                           "free-running cameras, from `panorama_stamps`) takes its field angle from its height: "
                           "its width holds the robot's rotation between the two captures; a large value keeps "
                           "every width (cbc_perception.detector.HeightCue)", 0.0)
        height_weight = declare(self, "field_angle_height_weight", -1.0,
                                "weight of the height's field angle in its mean with the width's, for a box whose "
                                "width and height both hold its range; < 0 = the model's calibration (metadata "
                                "height_weight, cbc detector calibrate), 0 = the width alone", -1.0, 1.0)
        robot_height = declare(self, "robot_height_m", robot.height_m, "the robots' height, m", 0.0)
        diameter = declare(self, "robot_diameter_m", robot.diameter_m, "the robots' diameter, m", 0.0)
        use_camera_stamps = declare(self, "camera_stamps", True,
                                    "stamp each detection with its camera frame's capture time from `panorama_stamps` "
                                    "(each panorama waits for its stamps); false: with the panorama's stamp")
        if not model:
            raise ConfigError("model", model, "a detector.onnx; make one with `cbc detector train --out DIR`")
        self.detector = OnnxDetector(model, threads)
        if score >= 0:
            self.detector.config.score_threshold = score
        self.rig = rig = load_rig(camera_file or None, profile)
        self.panorama = rig.panorama
        self.height_cue = self.detector.height_cue(rig, robot_height, diameter, gap_half_widths=gap,
                                                   partly_hidden=use_height, width_max_capture_gap_s=seam_gap,
                                                   height_weight=None if height_weight < 0 else height_weight)
        if not self.height_cue.usable():
            self.get_logger().warning(f"partly_hidden_from_height, width_max_capture_gap_s and "
                                      f"field_angle_height_weight: off, the camera "
                                      f"({rig.camera_height_m:g} m) is not between the robots' bottom and top "
                                      f"(robot_height_m {robot_height:g}): every field angle from the box width")
        self.pub = self.create_publisher(DetectionArray, "detections", QoSProfile(depth=10))
        self.create_subscription(Image, "panorama", self.on_panorama, qos_profile_sensor_data)
        self.pairs = None
        if use_camera_stamps:
            self.pairs = StampPairs()     # camera stamps (kept) and the panoramas waiting for theirs
            self.create_subscription(CameraStamps, "panorama_stamps", self.on_camera_stamps, QoSProfile(depth=10))
        self.bad_log, self.waiting_log = Throttle(1.0), Throttle(1.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        cfg = self.detector.config
        self.get_logger().info(f"model {model} (input {cfg.input_width}x{cfg.input_height} px, score threshold "
                               f"{cfg.score_threshold:g}), camera profile {profile}, panorama "
                               f"{self.panorama.width_px}x{self.panorama.height_px} px, camera stamps "
                               f"{'on' if use_camera_stamps else 'off'}")

    def on_camera_stamps(self, msg: CameraStamps) -> None:
        if len(msg.camera_stamps) != len(self.rig.cameras):
            if self.bad_log():
                self.get_logger().warning(f"panorama_stamps: dropped a message with {len(msg.camera_stamps)} camera "
                                          f"stamps; the camera YAML has {len(self.rig.cameras)} cameras")
            return
        camera_stamps_ns = np.array([stamp_to_ns(t) for t in msg.camera_stamps], np.int64)
        panorama = self.pairs.add_reference(stamp_to_ns(msg.header.stamp), camera_stamps_ns)
        if panorama is not None:
            self.detect(panorama, camera_stamps_ns)

    def on_panorama(self, msg: Image) -> None:
        if self.pairs is None:
            self.detect(msg, None)
            return
        camera_stamps_ns = self.pairs.add_waiting(stamp_to_ns(msg.header.stamp), msg)
        if camera_stamps_ns is not None:
            self.detect(msg, camera_stamps_ns)
        elif self.pairs.oldest_waiting_age_s() > 0.5 and self.waiting_log():
            self.get_logger().warning(f"{len(self.pairs.waiting)} panorama(s) wait for their `panorama_stamps` "
                                      "(cbc_msgs/CameraStamps) for over 0.5 s of stamp time; without a stitcher "
                                      "that publishes them, set camera_stamps:=false")

    def detect(self, msg: Image, camera_stamps_ns: np.ndarray | None) -> None:
        """Publish the detections of panorama `msg`, each stamped with its camera's capture time
        (camera_stamps_ns [n_cameras]; None: the panorama's stamp)."""
        try:
            img = image_array(msg, (self.panorama.height_px, self.panorama.width_px), "rgb8")
        except InputError as exc:
            if self.bad_log():
                self.get_logger().warning(f"panorama: dropped a frame: {exc.problem}")
            return
        with Timed(self.stats):
            captures = None if camera_stamps_ns is None else CameraCaptures(self.rig, camera_stamps_ns)
            boxes, scores, bearings, angles = panorama_measurements(*self.detector.detect(img), self.panorama,
                                                                      self.fragment_aspect, self.height_cue, captures)
            capture_ns = None if captures is None else captures.box_stamps_ns(boxes)
            out = detection_array_msg(stamp_to_ns(msg.header.stamp), msg.header.frame_id, boxes, scores, bearings,
                                      angles, None, img.shape[:2], capture_stamps_ns=capture_ns)
            self.pub.publish(out)


def main(args=None) -> int:
    return run_nodes([DetectorNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
