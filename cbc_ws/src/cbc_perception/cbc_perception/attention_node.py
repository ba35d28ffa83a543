"""attention_node: the visual-attention map masks the detections down to the selected ones.

Subscribes `attention_input` (rgb8) and `detections`, pairs them by stamp, runs the
attention U-Net (onnxruntime) and publishes `attention` (sensor_msgs/Image, 32FC1, the
map scaled to a maximum of 1, stamped like the panorama) and `selected`
(cbc_msgs/DetectionArray): the detections whose box reaches `threshold` in the map,
with their attention score filled in.

    ros2 run cbc_perception attention_node --ros-args -r __ns:=/robot_1 -p model:=models/attention_cpu.onnx
"""

from __future__ import annotations

import numpy as np
from cbc_msgs.msg import DetectionArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image

from cbc_sim.errors import ConfigError, InputError
from cbc_sim.node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from cbc_sim.ros_convert import image_array, image_msg, stamp_to_ns

from .attention import OnnxAttention, box_attention
from .stamp_pairs import StampPairs


class AttentionNode(Node):
    def __init__(self) -> None:
        super().__init__("attention")
        model = declare(self, "model", "", "attention.onnx (cbc attention train)")
        threads = declare(self, "threads", 1, "onnxruntime intra-op threads", 1, 64)
        self.threshold = declare(self, "threshold", 0.3, "select a detection when the map's max in its box "
                                 "reaches this (map max = 1)", 0.0, 1.0)
        if not model:
            raise ConfigError("model", model, "an attention.onnx; make one with `cbc attention train`")
        self.net = OnnxAttention(model, threads)
        self.size = (self.net.config.input_height, self.net.config.input_width)
        self.att_pub = self.create_publisher(Image, "attention", qos_profile_sensor_data)
        self.sel_pub = self.create_publisher(DetectionArray, "selected", QoSProfile(depth=10))
        self.create_subscription(Image, "attention_input", self.on_image, qos_profile_sensor_data)
        self.create_subscription(DetectionArray, "detections", self.on_detections, QoSProfile(depth=10))
        self.pairs = StampPairs()     # attention maps (kept) and the detections waiting for theirs
        self.bad_log = Throttle(1.0)
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        self.get_logger().info(f"model {model} (input {self.size[1]}x{self.size[0]} px), selection threshold "
                               f"{self.threshold:g}")

    def on_image(self, msg: Image) -> None:
        try:
            img = image_array(msg, self.size, "rgb8")
        except InputError as exc:
            if self.bad_log():
                self.get_logger().warning(f"attention_input: dropped a frame: {exc.problem}")
            return
        t = stamp_to_ns(msg.header.stamp)
        with Timed(self.stats):
            att = self.net(img).astype(np.float32)
        self.att_pub.publish(image_msg(att, t, msg.header.frame_id, "32FC1"))
        waiting = self.pairs.add_reference(t, att)
        if waiting is not None:
            self.select(waiting, att)

    def on_detections(self, msg: DetectionArray) -> None:
        att = self.pairs.add_waiting(stamp_to_ns(msg.header.stamp), msg)
        if att is not None:
            self.select(msg, att)

    def select(self, msg: DetectionArray, att: np.ndarray) -> None:
        boxes = np.array([[d.u_min_px, d.v_min_px, d.u_max_px, d.v_max_px] for d in msg.detections]).reshape(-1, 4)
        size = (msg.panorama_height_px, msg.panorama_width_px)
        scores = box_attention(att, boxes, size) if len(boxes) else np.zeros(0)
        out = DetectionArray(header=msg.header, panorama_stamp=msg.panorama_stamp,
                             panorama_width_px=msg.panorama_width_px, panorama_height_px=msg.panorama_height_px)
        for d, s in zip(msg.detections, scores):
            if s >= self.threshold:
                d.attention = float(s)
                out.detections.append(d)
        self.sel_pub.publish(out)


def main(args=None) -> int:
    return run_nodes([AttentionNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
