"""busy_node: a node that only exchanges messages, for `cbc bench teardown`.

It publishes a std_msgs/String on each of `topics` shared topics (`/bench_teardown_<k>`) at
`rate_hz` and subscribes to all of them, so that a dozen of these processes give every one
many matched remote writers and readers, and its main thread is almost always inside a
callback or rclpy's take when a SIGINT comes.  It stops through `run_nodes` as every CBC
node does, so the bench measures that path: the stop between callbacks, then the teardown
under its watchdog.
"""

from __future__ import annotations

from rclpy.node import Node
from std_msgs.msg import String

from .node_runtime import declare, run_nodes

READY_LINE = "busy_node: spinning"      # printed once every endpoint exists (the bench waits for it)


class BusyNode(Node):
    def __init__(self) -> None:
        super().__init__("busy_node")
        topics = declare(self, "topics", 6, "shared topics to publish and subscribe to", 1, 100)
        rate_hz = declare(self, "rate_hz", 20.0, "publications per topic and second", 0.1, 1000.0)
        self.topic_publishers = [self.create_publisher(String, f"/bench_teardown_{k}", 10) for k in range(topics)]
        for k in range(topics):
            self.create_subscription(String, f"/bench_teardown_{k}", lambda msg: None, 10)
        self.count = 0
        self.create_timer(1.0 / rate_hz, self.publish_all)
        print(READY_LINE, flush=True)

    def publish_all(self) -> None:
        self.count += 1
        msg = String(data=str(self.count))
        for pub in self.topic_publishers:
            pub.publish(msg)


def main(args=None) -> int:
    return run_nodes([BusyNode], args)
