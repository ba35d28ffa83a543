"""One simulated world and the messages that describe it, step by step.

`SimWorld` is what `sim_node` publishes and what `cbc sim record` writes into a bag:
one code path for both, so a recorded bag and a live run carry the same topics.

Topics (absolute; i = robot index, k = camera index):
  /swarm/ground_truth              cbc_msgs/SwarmState   every step, true graph included
  /robot_<i>/odom                  nav_msgs/Odometry     every step (pose world, twist body)
  /robot_<i>/expert_cmd            geometry_msgs/Twist   what the expert would command now
  /robot_<i>/camera_<k>/image_raw  sensor_msgs/Image     every `frame_every` steps, rgb8

Cameras are triggered together at each step's time unless `camera_delays_s` says otherwise:
camera k's frame is then captured that long before the step's time (stamped so, the world
drawn as it was then, between the last two steps), as free-running cameras' frames are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import ros_convert as rc
from .camera import CameraRig
from .errors import ConfigError
from .kinematics import clip_command, interpolate_pose, rotate
from .params import SimParams
from .push import FollowerPush, check_push
from .render import Renderer, RenderOptions
from .scenarios import make_swarm

GROUND_TRUTH_TOPIC = "/swarm/ground_truth"


def robot_ns(i: int) -> str:
    return f"robot_{i}"


def robot_frame(i: int) -> str:
    return f"robot_{i}/base_link"


@dataclass
class Outputs:
    """Messages of one step, grouped by kind so that a node can pick QoS per kind."""

    state: list          # (topic, msg): ground truth, odometry, expert commands
    images: list         # (topic, msg)


def checked_camera_delays(delays: list | None, n_cameras: int, dt_s: float,
                          parameter: str = "camera_delays_s", unit: str = "s") -> np.ndarray | None:
    """Free-running cameras' delays in s [n_cameras], from one delay for all or one per camera,
    each in [0, dt_s), given in `unit` (s or ms; an error names `parameter`); None where every
    camera is captured at the step (None, or all zero)."""
    if delays is None:
        return None
    scale = {"s": 1.0, "ms": 1e-3}[unit]
    d = np.asarray(delays, float).reshape(-1) * scale
    if len(d) not in (1, n_cameras) or not np.isfinite(d).all() or (d < 0).any() or (d >= dt_s).any():
        raise ConfigError(parameter, list(delays), f"one delay for all cameras or one per camera ({n_cameras}), "
                          f"each in [0, {dt_s / scale:g}) {unit} (one integration step)")
    d = np.broadcast_to(d, (n_cameras,)).copy()
    return None if not d.any() else d


def capture_poses(previous_pose: tuple, pose: tuple, delays_s: np.ndarray, dt_s: float) -> list:
    """[(pos [N, 2], yaw [N])] per camera: the swarm when camera k captured its frame, delays_s[k]
    before the step whose poses are `pose`, linear between the previous step's and this one's."""
    return [interpolate_pose(*previous_pose, *pose, 1.0 - float(d) / dt_s) for d in delays_s]


class SimWorld:
    def __init__(self, params: SimParams, seed: int = 0, rig: CameraRig | None = None,
                 render_options: RenderOptions | None = None, frame_every: int = 1,
                 push_std_mps: float = 0.0, push_time_s: float = 1.0, camera_delays_s: list | None = None) -> None:
        """push_std_mps > 0: the followers are pushed off their commanded motion after every
        step (cbc_sim.push; positions only, odometry does not see it).  camera_delays_s: how long
        before each step's time every camera's frame is captured, s, one per camera or one for
        all, each in [0, dt_s) (None: all at the step's time)."""
        params.validate()
        check_push(push_std_mps, push_time_s, "--push-std", "--push-time")
        self.params = params
        self.rng = np.random.default_rng(seed)
        self.swarm = make_swarm(params, 1, self.rng)
        self.push = FollowerPush(self.swarm, push_std_mps, push_time_s, [seed, 0, 1]) if push_std_mps > 0 else None
        self.n_robots = self.swarm.n_agents
        self.step_index = 0
        self.rig = rig
        self.frame_every = max(1, int(frame_every))
        self.renderer = Renderer(rig, params.robot, seed, render_options) if rig is not None else None
        self.camera_delays_s = self._checked_delays(camera_delays_s)
        self.previous_pose = (self.swarm.pos[0].copy(), self.swarm.yaw[0].copy())   # before the last step
        self.last_cmd = np.zeros((self.n_robots, 3))
        self.measured_twist = np.zeros((self.n_robots, 3))   # odometry [vx, vy, omega], body frame
        self._expert_cmd, self._adj = self.swarm.expert_command()

    @property
    def stamp_ns(self) -> int:
        return int(round(self.step_index * self.params.dt_s * 1e9))

    @property
    def time_s(self) -> float:
        return self.step_index * self.params.dt_s

    @property
    def expert_cmd(self) -> np.ndarray:
        """Expert command [N, 3] in the current state."""
        return self._expert_cmd[0]

    @property
    def adjacency(self) -> np.ndarray:
        """True interaction graph [N, N] in the current state."""
        return self._adj[0]

    def frame_due(self) -> bool:
        return self.renderer is not None and self.step_index % self.frame_every == 0

    def _checked_delays(self, delays_s: list | None) -> np.ndarray | None:
        return None if self.rig is None else checked_camera_delays(delays_s, len(self.rig.cameras),
                                                                   self.params.dt_s)

    def camera_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(images [N, K, H, W, 3], capture stamps [K] ns) of this step's frames: each camera
        draws the world at its capture time, linear between the last two steps' poses."""
        sw, t = self.swarm, self.stamp_ns
        if self.camera_delays_s is None:
            frames, _, _ = self.renderer.render_swarm(sw.pos[0], sw.yaw[0])
            return frames, np.full(len(self.rig.cameras), t, np.int64)
        # before the first step previous_pose is the current one: every camera draws it
        poses = capture_poses(self.previous_pose, (sw.pos[0], sw.yaw[0]), self.camera_delays_s, self.params.dt_s)
        frames, _ = self.renderer.render_swarm_per_camera(poses)
        stamps = t - np.round(self.camera_delays_s * 1e9).astype(np.int64)
        return frames, np.maximum(stamps, 0)      # the first step has nothing before it

    def outputs(self, with_images: bool = True) -> Outputs:
        sw, t = self.swarm, self.stamp_ns
        ids = np.arange(self.n_robots)
        cmd = self.last_cmd
        state = [(GROUND_TRUTH_TOPIC, rc.swarm_state_msg(t, ids, sw.pos[0], sw.yaw[0], sw.vel[0], cmd[:, 2],
                                                         sw.group[0], self.adjacency.astype(np.uint8)))]
        for i in ids:
            state.append((f"/{robot_ns(i)}/odom",
                          rc.odometry_msg(t, robot_frame(i), sw.pos[0, i], float(sw.yaw[0, i]),
                                          self.measured_twist[i])))
            state.append((f"/{robot_ns(i)}/expert_cmd", rc.twist_msg(self.expert_cmd[i])))
        images = []
        if with_images and self.frame_due():
            frames, stamps_ns = self.camera_frames()
            for i in ids:
                for k, cam in enumerate(self.rig.cameras):
                    images.append((f"/{robot_ns(i)}/{cam.topic}",
                                   rc.image_msg(frames[i, k], int(stamps_ns[k]), f"{robot_ns(i)}/{cam.name}_optical")))
        return Outputs(state, images)

    def step(self, commands: np.ndarray | None = None, controlled: np.ndarray | None = None) -> None:
        """Advance one step.

        commands [N, 3] body-frame commands for the robots where `controlled` [N] is
        True (default: all); the others, and every robot when commands is None, get
        the expert's command (leaders follow their path, walkers wander).
        """
        cmd = self.expert_cmd.copy()
        if commands is not None:
            use = np.ones(self.n_robots, bool) if controlled is None else np.asarray(controlled, bool)
            cmd[use] = np.asarray(commands, float).reshape(self.n_robots, 3)[use]
        p = self.params.robot
        self.previous_pose = (self.swarm.pos[0].copy(), self.swarm.yaw[0].copy())
        self.last_cmd = clip_command(cmd, p.max_speed_mps, p.max_omega_radps)
        self.swarm.step(self.last_cmd[None])
        if self.push is not None:
            self.push.apply(self.swarm, self.params.dt_s)
        self.step_index += 1
        # What odometry measures: the motion that happened, heading disturbance included
        # (a gyro sees it), in the body frame at the end of the step.
        self.measured_twist = np.c_[rotate(self.swarm.vel[0], -self.swarm.yaw[0]), self.swarm.yaw_rate[0]]
        self._expert_cmd, self._adj = self.swarm.expert_command()

    def followers(self) -> np.ndarray:
        """[N] bool: the robots a cloned policy drives (followers)."""
        from .params import FOLLOWER
        return self.swarm.role[0] == FOLLOWER
