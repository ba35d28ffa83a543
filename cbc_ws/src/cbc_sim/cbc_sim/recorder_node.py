"""recorder_node: record live topics into a rosbag2 MCAP bag (there is no `ros2 bag` here).

Subscribes raw (CDR bytes, no deserialisation) to every topic whose name matches
one of `topics` (shell-style patterns: '*' matches any run of characters, '/'
included, e.g. '/robot_*/odom'; empty = every topic),
discovering new topics as they appear, and writes them stamped with the node's
clock (sim time under use_sim_time).  The bag is renamed into place on shutdown.
Each time a topic's subscription matches a publisher it logs
"matched N publisher(s) on TOPIC", so a caller can start its data source only once
the recorder is really connected (subscribing is not yet receiving).

    ros2 run cbc_sim recorder_node --ros-args -p out:=bags/run1 -p "topics:=['/swarm/*']"
"""

from __future__ import annotations

import fnmatch
import importlib

import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from .bag import BagWriter
from .errors import ConfigError
from .node_runtime import declare, run_nodes


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        out = declare(self, "out", "", "bag directory to write (must not exist)")
        self.patterns = list(declare(self, "topics", [""], "topic names or shell-style patterns ('/robot_*/odom'); [''] = all"))
        self.patterns = [p for p in self.patterns if p]
        self.finished = False
        if not out:
            raise ConfigError("out", out, "a bag path, e.g. -p out:=bags/run1")
        self.bag = BagWriter(out)
        self.bag_closed = False
        self.subscribed = {}
        self.heard = set()
        # topic discovery runs on wall time: under use_sim_time a ROS-clock timer would not fire
        # before the first /clock message, and the recorder would miss the start of the run
        self.create_timer(0.2, self.discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording {self.patterns or 'all topics'} into {out}")

    def wanted(self, topic: str) -> bool:
        if not self.patterns:
            return topic not in ("/rosout", "/parameter_events")
        return any(fnmatch.fnmatchcase(topic, p) for p in self.patterns)

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscribed or not self.wanted(topic) or len(types) != 1:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            msgtype = types[0]
            self.subscribed[topic] = self.create_subscription(
                message_class(msgtype), topic, lambda data, t=topic, m=msgtype: self.on_message(t, m, data),
                qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(matched=lambda info, t=topic: self.on_matched(t, info)))

    def on_matched(self, topic: str, info) -> None:
        if info.current_count_change > 0:
            self.get_logger().info(f"matched {info.current_count} publisher(s) on {topic}")

    def on_message(self, topic: str, msgtype: str, data: bytes) -> None:
        if topic not in self.heard:
            self.heard.add(topic)
            self.get_logger().info(f"first message on {topic} ({msgtype})")
        self.bag.write_raw(topic, msgtype, self.get_clock().now().nanoseconds, data)

    def close_files(self) -> None:
        """Close the bag (renamed into place); run_nodes calls it before the middleware teardown."""
        if not self.bag_closed:
            path = self.bag.close()
            self.bag_closed = True
            rclpy.logging.get_logger(f"cbc.{self.get_name()}").info(
                f"wrote {self.bag.count} messages on {len(self.subscribed)} topics to {path}")

    def destroy_node(self) -> None:
        self.close_files()
        super().destroy_node()


def main(args=None) -> int:
    return run_nodes([RecorderNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
