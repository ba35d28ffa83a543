"""sim_node: the simulated swarm as ROS topics, owner of /clock (sim time).

Publishes what `SimWorld` describes (ground truth, per-robot odometry, expert
commands, camera frames) and /clock.  mode:=expert moves every robot with the
expert; mode:=closed_loop moves the followers with their robot_<i>/cmd_vel
(leaders keep their path, walkers wander).  lockstep:=true waits, after
publishing step k, for one new command from every driven robot before stepping,
so a closed-loop result does not depend on CPU speed; before the first step it
waits until every `lockstep_ready_topics` topic of every driven robot has a
publisher and a subscriber (the launcher lists the whole perception chain).  Camera frames
go best-effort (sensor-data QoS), so one can be lost on a loaded machine, and then that
robot's chain has nothing to answer: every `lockstep_resend_s` of waiting the step's frames
are published again to the robots still silent (a lost frame cost a 10-s stall before:
72 of them in a 40-s flocking run with 4 chains on 2 cores, 2026-12-18).  Most such losses
came from Fast DDS's 512 KiB shared-memory segment, which a step's frames overflow: `cbc
launch` gives this process a segment that holds them (cbc_sim/dds_profile.py); started by
hand with many robots' cameras subscribed, pass it such a profile too.

    ros2 run cbc_sim sim_node --ros-args -p scenario:=two_groups -p mode:=closed_loop -p lockstep:=true
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import Twist
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg

from . import ros_convert as rc
from .camera import load_rig
from .errors import ConfigError
from .node_runtime import ComputeStats, Throttle, Timed, add_stats_reporting, declare, run_nodes
from .params import GRAPH_RULES, ScenarioParams, world_params
from .render import RenderOptions
from .sim_world import SimWorld, robot_ns

CLOCK_REPEAT_S = 0.1      # wall time between repeats of /clock while lockstep waits

# Ground truth, odometry and the expert's commands: reliable, and a history deep enough that a
# subscriber falling behind for a moment loses nothing.  In lockstep the simulation runs faster
# than real time (3 s of sim time in 0.7 s with frames off), and with a history of 10 a
# recorder busy with its first message lost 23 ground-truth steps (test_sim_nodes, 2026-12-23).
STATE_QOS = QoSProfile(depth=100)


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim")
        self.finished = False
        self.exit_code = 0
        scenario = declare(self, "scenario", "two_groups", "flocking | two_groups")
        mode = declare(self, "mode", "expert", "expert: every robot follows the expert; closed_loop: "
                       "followers follow robot_<i>/cmd_vel")
        seed = declare(self, "seed", 0, "random seed of the world", 0)
        n_robots = declare(self, "robots", 5, "number of robots (two_groups: 3-5, flocking: >= 2)", 2, 64)
        rules = declare(self, "rules", list(GRAPH_RULES), "flocking: the graph rules the simulation's rule is "
                        "drawn from (" + " | ".join(GRAPH_RULES) + ")")
        area_m = declare(self, "area_m", ScenarioParams.area_m, "flocking: side of the square the robots start "
                         "in, m", 0.0)
        dt_s = declare(self, "dt_s", 1.0 / 30.0, "integration step, s (30 Hz)", 1e-4, 1.0)
        self.duration_s = declare(self, "duration_s", 0.0, "stop (and exit 0) after this much sim time, s; 0 = run forever", 0.0)
        self.lockstep = declare(self, "lockstep", False, "wait for every driven robot's cmd_vel before each step")
        self.lockstep_timeout_s = declare(self, "lockstep_timeout_s", 10.0, "wall time to wait for silent robots "
                                          "before stepping anyway, s", 0.01)
        self.real_time_factor = declare(self, "real_time_factor", 1.0, "sim seconds per wall second when not "
                                        "in lockstep; 0 = as fast as possible", 0.0)
        self.startup_wait_s = declare(self, "startup_wait_s", 0.0, "wall time to wait before the first step "
                                      "(lets subscribers connect), s", 0.0)
        self.ready_topics = [t for t in declare(
            self, "lockstep_ready_topics", ["cmd_vel"], "lockstep: topics (relative to robot_<i>) that need a "
            "publisher and a subscriber for every driven robot before the first step") if t]
        self.ready_timeout_s = declare(self, "lockstep_ready_timeout_s", 60.0, "longest wait for those "
                                       "topics before starting anyway, s", 0.0)
        self.resend_s = declare(self, "lockstep_resend_s", 1.0, "lockstep: publish the step's camera frames again "
                                "to the robots still silent after this much waiting, s (a lost frame); 0 = never",
                                0.0)
        render = declare(self, "render", True, "render and publish camera frames")
        profile = declare(self, "camera_profile", "cpu", "profile of the camera YAML (cpu | paper)")
        camera_file = declare(self, "camera_file", "", "camera YAML; empty = cbc_sim's config/cameras.yaml")
        frame_every = declare(self, "frame_every", 1, "publish frames every this many steps", 1)
        randomize = declare(self, "render_randomize", False, "randomise colours, textures and lighting")
        noise = declare(self, "render_noise_std", 2.0, "Gaussian pixel noise, 0-255 units", 0.0)
        delays_s = declare(self, "camera_delays_s", [0.0], "how long before each step's time every camera's frame "
                           "is captured, s, one per camera or one for all, each in [0, dt_s): free-running cameras "
                           "(frames stamped and drawn at their capture time); [0.0]: all at the step's time")
        self.mode = mode
        if mode not in ("expert", "closed_loop"):
            raise ConfigError("mode", mode, "expert or closed_loop")
        params = world_params(scenario, n_robots, dt_s, rules, area_m)
        rig = load_rig(camera_file or None, profile) if render else None
        self.world = SimWorld(params, seed, rig, RenderOptions(randomize=randomize, noise_std=noise), frame_every,
                              camera_delays_s=list(delays_s))
        n = self.world.n_robots
        self.driven = self.world.followers() if mode == "closed_loop" else np.zeros(n, bool)

        self.clock_pub = self.create_publisher(ClockMsg, "/clock", 10)
        # Every publisher exists from the start, so that subscribers (recorders, the robots'
        # nodes) can connect during startup_wait_s and miss nothing.
        self.pubs = {}
        first = self.world.outputs()
        for topic, msg in first.state:
            self._publisher(topic, msg, STATE_QOS)
        for topic, msg in first.images:
            self._publisher(topic, msg, qos_profile_sensor_data)
        self.commands = np.zeros((n, 3))
        self.fresh = np.zeros(n, bool)
        self.bad_cmd_log = Throttle(1.0)
        self.ready_log = Throttle(2.0)
        for i in np.nonzero(self.driven)[0]:
            self.create_subscription(Twist, f"/{robot_ns(i)}/cmd_vel",
                                     lambda msg, i=int(i): self.on_cmd(i, msg), QoSProfile(depth=10))
        self.stats = ComputeStats()
        add_stats_reporting(self, self.stats)
        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.t_start = time.monotonic() + self.startup_wait_s
        self.wait_started = None
        self.clock_sent = 0.0
        self.step_images = []           # (topic, msg) of the current step's frames, for re-sending
        self.frames_resent = 0
        self.resent_at = 0.0
        self.resend_log = Throttle(5.0)
        self.published_step = -1
        period = 0.001 if (self.lockstep or self.real_time_factor == 0) else params.dt_s / self.real_time_factor
        self.timer = self.create_timer(period, self.tick, clock=self.wall)
        world = (f" (rules {', '.join(params.scenario.rules)}, start square {params.scenario.area_m:g} m)"
                 if scenario == "flocking" else "")
        self.get_logger().info(f"{scenario}: {n} robots{world}, mode {mode}, lockstep {self.lockstep}, "
                               f"frames {'on (' + profile + ')' if render else 'off'}")

    def on_cmd(self, i: int, msg: Twist) -> None:
        cmd = rc.twist_array(msg)
        if not np.isfinite(cmd).all():
            if self.bad_cmd_log():
                self.get_logger().warning(f"robot_{i}/cmd_vel: dropped a command with NaN or inf")
            return
        self.commands[i] = cmd
        self.fresh[i] = True

    def publish_state(self) -> None:
        with Timed(self.stats):
            out = self.world.outputs()
            self.publish_clock()
            for topic, msg in out.state:
                self._publisher(topic, msg, STATE_QOS).publish(msg)
            for topic, msg in out.images:
                self._publisher(topic, msg, qos_profile_sensor_data).publish(msg)
        self.step_images = out.images
        self.published_step = self.world.step_index
        self.fresh[:] = False
        self.wait_started = self.resent_at = time.monotonic()

    def resend_frames(self, silent: np.ndarray) -> None:
        """Publish the current step's frames again to the robots in `silent` (lockstep)."""
        prefixes = tuple(f"/{robot_ns(int(i))}/" for i in np.nonzero(silent)[0])
        for topic, msg in self.step_images:
            if topic.startswith(prefixes):
                self.pubs[topic].publish(msg)
        self.frames_resent += 1
        self.resent_at = time.monotonic()
        if self.resend_log():
            names = ", ".join(p.strip("/") for p in prefixes)
            self.get_logger().info(f"lockstep: step {self.world.step_index}'s frames sent again to {names} "
                                   f"({self.frames_resent} re-sends so far; a frame lost on the way)")

    def publish_clock(self) -> None:
        self.clock_pub.publish(ClockMsg(clock=rc.ns_to_stamp(self.world.stamp_ns)))
        self.clock_sent = time.monotonic()

    def _publisher(self, topic: str, msg, qos):
        pub = self.pubs.get(topic)
        if pub is None:
            pub = self.pubs[topic] = self.create_publisher(type(msg), topic, qos)
        return pub

    def robots_not_ready(self) -> list[str]:
        """Topics of driven robots that still lack a publisher or a subscriber."""
        missing = []
        for i in np.nonzero(self.driven)[0]:
            for rel in self.ready_topics:
                topic = f"/{robot_ns(int(i))}/{rel}"
                if self.count_publishers(topic) == 0 or self.count_subscribers(topic) == 0:
                    missing.append(topic)
        return missing

    def tick(self) -> None:
        if self.finished or time.monotonic() < self.t_start:
            return
        if self.published_step < 0 and self.lockstep and self.driven.any():
            missing = self.robots_not_ready()
            if missing and time.monotonic() < self.t_start + self.ready_timeout_s:
                if self.ready_log():
                    self.get_logger().info(f"lockstep: waiting for {', '.join(missing[:4])}"
                                           f"{' ...' if len(missing) > 4 else ''}")
                return
            if missing:
                self.get_logger().warning(f"lockstep: starting without {', '.join(missing)}")
        if self.published_step < self.world.step_index:
            self.publish_state()
            return
        if self.duration_s > 0 and self.world.time_s >= self.duration_s - 1e-9:
            self.get_logger().info(f"reached duration {self.duration_s:.2f} s of sim time")
            self.finished = True
            return
        if self.lockstep and self.driven.any():
            waiting = self.driven & ~self.fresh
            if waiting.any():
                now = time.monotonic()
                if now - self.wait_started < self.lockstep_timeout_s:
                    # rclpy's time source takes /clock best-effort: a lost clock message would
                    # stall the controllers, so repeat the current time while waiting.
                    if now - self.clock_sent > CLOCK_REPEAT_S:
                        self.publish_clock()
                    if self.resend_s > 0 and self.step_images and now - self.resent_at >= self.resend_s:
                        self.resend_frames(waiting)
                    return
                silent = ", ".join(f"robot_{i}" for i in np.nonzero(waiting)[0])
                self.get_logger().warning(f"lockstep: no cmd_vel from {silent} for step {self.world.step_index} "
                                          f"within {self.lockstep_timeout_s:.1f} s; stepping with their last command")
        self.world.step(self.commands if self.driven.any() else None, self.driven)
        self.publish_state()


def main(args=None) -> int:
    return run_nodes([SimNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
