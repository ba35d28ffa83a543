"""A scripted commander for lockstep tests: a real rclpy node (run as its own process).

For every odometry message of a driven robot it publishes one cmd_vel computed only
from that message: the world velocity 0.3 (target - p) toward (i, 0), in the body
frame, and a constant yaw rate.  Its output is a pure function of the sim's state.
"""

import sys

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile

from cbc_sim.node_runtime import run_nodes


class ScriptedCommander(Node):
    def __init__(self, robots):
        super().__init__("scripted_commander")
        self.pubs = {}
        for i in robots:
            self.pubs[i] = self.create_publisher(Twist, f"/robot_{i}/cmd_vel", QoSProfile(depth=10))
            self.create_subscription(Odometry, f"/robot_{i}/odom", lambda m, i=i: self.on_odom(i, m),
                                     QoSProfile(depth=10))

    def on_odom(self, i, msg):
        q = msg.pose.pose.orientation
        yaw = np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        p = np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])
        v = 0.3 * (np.array([float(i), 0.0]) - p)
        c, s = np.cos(-yaw), np.sin(-yaw)
        cmd = Twist()
        cmd.linear.x, cmd.linear.y = float(c * v[0] - s * v[1]), float(s * v[0] + c * v[1])
        cmd.angular.z = 0.2
        self.pubs[i].publish(cmd)


def main():
    robots = [int(a) for a in sys.argv[1].split(",")]
    # the project's node runner: SIGINT/SIGTERM stop it between callbacks, exit 0
    return run_nodes([lambda: ScriptedCommander(robots)], sys.argv[:1])


if __name__ == "__main__":
    raise SystemExit(main())
