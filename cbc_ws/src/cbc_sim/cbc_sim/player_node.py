"""player_node: play a rosbag2 bag into ROS with /clock (there is no `ros2 bag play` here).

Publishes every message of the chosen topics (empty = all) as recorded (CDR bytes,
no deserialisation) in time order, with /clock following the bag timestamps, at
`rate` times real time; waits `startup_wait_s` first so that subscribers connect
(and, with `wait_for_subscribers`, until every played topic has `min_subscribers`
subscribers, at most `subscriber_timeout_s`); exits 0 at the end of the bag.

    ros2 run cbc_sim player_node --ros-args -p bag:=bags/sample_two_groups -p rate:=1.0
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg

from .bag import open_bag
from .errors import ConfigError
from .node_runtime import declare, run_nodes
from .recorder_node import message_class
from .ros_convert import ns_to_stamp


class PlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("player")
        bag = declare(self, "bag", "", "bag directory to play")
        topics = [t for t in declare(self, "topics", [""], "topics to play; [''] = all") if t]
        self.rate = declare(self, "rate", 1.0, "playback speed, multiple of real time", 1e-3)
        wait = declare(self, "startup_wait_s", 2.0, "wall time before the first message, s", 0.0)
        self.wait_for_subscribers = declare(self, "wait_for_subscribers", False,
                                            "also wait until every played topic has min_subscribers subscribers")
        self.min_subscribers = declare(self, "min_subscribers", 1, "with wait_for_subscribers: subscribers "
                                       "every played topic waits for (several nodes fed by one bag)", 1)
        self.subscriber_deadline = time.monotonic() + declare(
            self, "subscriber_timeout_s", 30.0, "longest wait for subscribers, s", 0.0)
        self.finished = False
        if not bag:
            raise ConfigError("bag", bag, "a bag path, e.g. -p bag:=bags/sample_two_groups")
        self.reader = open_bag(bag)
        self.reader_closed = False
        conns = [c for c in self.reader.connections if not topics or c.topic in topics]
        self.pubs = {}
        for c in conns:
            qos = qos_profile_sensor_data if c.msgtype == "sensor_msgs/msg/Image" else QoSProfile(depth=50)
            self.pubs[c.topic] = self.create_publisher(message_class(c.msgtype), c.topic, qos)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", 10)
        self.messages = self.reader.messages(connections=conns)
        self.t0_wall = time.monotonic() + wait
        self.t0_bag = None
        self.pending = None
        self.count = 0
        # the player is the clock source: it paces itself on wall time, whatever use_sim_time says
        self.create_timer(0.002, self.tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"playing {len(conns)} topics of {bag} at {self.rate}x")

    def tick(self) -> None:
        now = time.monotonic()
        if now < self.t0_wall:
            return
        if self.t0_bag is None and self.wait_for_subscribers and now < self.subscriber_deadline:
            if any(pub.get_subscription_count() < self.min_subscribers for pub in self.pubs.values()):
                self.t0_wall = now + 0.5      # re-check; start 0.5 s after the last one matched
                return
        while True:
            if self.pending is None:
                try:
                    self.pending = next(self.messages)
                except StopIteration:
                    self.get_logger().info(f"end of bag after {self.count} messages")
                    self.finished = True
                    return
            conn, stamp, raw = self.pending
            if self.t0_bag is None:
                self.t0_bag = stamp
            due = self.t0_wall + (stamp - self.t0_bag) * 1e-9 / self.rate
            if due > now:
                return
            self.clock_pub.publish(ClockMsg(clock=ns_to_stamp(stamp)))
            self.pubs[conn.topic].publish(bytes(raw))
            self.count += 1
            self.pending = None

    def close_files(self) -> None:
        """Close the bag; run_nodes calls it before the middleware teardown."""
        if not self.reader_closed:
            self.reader.close()
            self.reader_closed = True

    def destroy_node(self) -> None:
        self.close_files()
        super().destroy_node()


def main(args=None) -> int:
    return run_nodes([PlayerNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
