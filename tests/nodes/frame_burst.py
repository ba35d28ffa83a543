"""One step's camera frames as a burst, between two real processes (tests/test_dds_shared_memory.py).

    frame_burst.py publish N WIDTH HEIGHT   N best-effort rgb8 image topics burst/cam_<k>; reads
                                            commands on stdin: "warm" publishes frame 1 on every
                                            topic, one every 20 ms; "burst" publishes frame 2 on
                                            every topic at once, k = 0 first, as sim_node does
    frame_burst.py subscribe N              prints "got <k> <frame>" for every image received

Each prints READY when its topics exist (the publisher once every topic has a subscriber).
"""

import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


def topics(n: int) -> list:
    return [f"burst/cam_{k}" for k in range(n)]


def frame(width: int, height: int, number: int) -> Image:
    msg = Image(height=height, width=width, encoding="rgb8", step=width * 3, data=bytes(width * height * 3))
    msg.header.stamp.sec = number
    return msg


def publish(node: Node, n: int, width: int, height: int) -> None:
    pubs = [node.create_publisher(Image, t, qos_profile_sensor_data) for t in topics(n)]
    while any(p.get_subscription_count() < 1 for p in pubs):
        time.sleep(0.05)
    print("READY", flush=True)
    for line in sys.stdin:
        if line.strip() == "warm":
            for p in pubs:
                p.publish(frame(width, height, 1))
                time.sleep(0.02)
        elif line.strip() == "burst":
            burst = [frame(width, height, 2) for _ in pubs]
            for p, msg in zip(pubs, burst):
                p.publish(msg)
        print(f"DONE {line.strip()}", flush=True)


def subscribe(node: Node, n: int) -> None:
    def on_image(k: int, msg: Image) -> None:
        print(f"got {k} {msg.header.stamp.sec}", flush=True)
    node.subs = [node.create_subscription(Image, t, lambda m, k=k: on_image(k, m), qos_profile_sensor_data)
                 for k, t in enumerate(topics(n))]
    print("READY", flush=True)


def main() -> None:
    role, n = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    node = Node(f"frame_burst_{role}")
    try:
        if role == "publish":
            publish(node, n, int(sys.argv[3]), int(sys.argv[4]))
        else:
            subscribe(node, n)
            rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
