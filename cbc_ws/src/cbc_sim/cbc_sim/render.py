"""Renderer: what each robot's four cameras see.

Robots are vertical cylinders of the real diameter and height, drawn as shaded
facets (a dark base and a coloured body) with correct perspective; occlusion is
painter's order from far to near.  Behind them: a textured floor plane, ray-cast
per pixel so that it moves with the robot, and a wall texture at infinity indexed
by world azimuth.  Domain randomisation (per episode: colours, textures, lighting;
per frame: noise, blur) is optional.

Every frame also comes with an id buffer (0 = no robot, j + 1 = robot index j)
and per-robot labels (projected centre, full and visible boxes, visible pixels),
from which detector labels are made after stitching.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import CameraRig
from .kinematics import rotate
from .params import RobotParams

N_FACETS = 24
BASE_HEIGHT_FRACTION = 0.3     # lower part of the body drawn dark (wheels, chassis)
FLOOR_TILE_M = 0.5
MAX_RENDER_DISTANCE_M = 12.0


@dataclass
class RenderOptions:
    randomize: bool = False      # per-episode colours, textures, lighting
    noise_std: float = 0.0       # per-frame Gaussian pixel noise (0-255 units)
    blur_sigma_px: float = 0.0   # per-frame Gaussian blur


@dataclass
class RobotLabel:
    camera: int
    robot: int
    center_px: tuple             # projection of the robot's centre at mid-height (u, v)
    box_px: tuple                # full silhouette box, clipped to the image (u0, v0, u1, v1)
    visible_box_px: tuple | None  # box of the pixels where this robot is in front
    visible_px: int
    total_px: int
    distance_m: float


class Renderer:
    def __init__(self, rig: CameraRig, robot: RobotParams, seed: int = 0,
                 options: RenderOptions | None = None) -> None:
        self.rig, self.robot = rig, robot
        self.options = options or RenderOptions()
        self.rng = np.random.default_rng(seed)
        cv2.setRNGSeed(int(seed))          # pixel noise comes from OpenCV's (fast) generator
        cam_h = rig.camera_height_m
        # Optical axes are horizontal, so every pixel of a column has the same azimuth (the
        # wall at infinity is looked up per column) and the floor is the rows below the
        # horizon; for those, the body-frame offset of the floor hit point is precomputed.
        self._column_azimuth, self._floor_row0, self._floor_offset, self._floor_fade = [], [], [], []
        for cam in rig.cameras:
            v, u = np.mgrid[0:cam.height_px, 0:cam.width_px] + 0.5
            rays = cam.pixel_rays(u, v)                                    # [H, W, 3] body frame
            row0 = int(np.argmax((rays[:, 0, 2] < -1e-3)))
            t = cam_h / -rays[row0:, :, 2]
            self._column_azimuth.append(np.arctan2(rays[0, :, 1], rays[0, :, 0]).astype(np.float32))
            self._floor_row0.append(row0)
            self._floor_offset.append((rays[row0:, :, :2] * t[..., None]).astype(np.float32))
            self._floor_fade.append(np.clip(t / 15.0, 0.0, 1.0)[..., None].astype(np.float32))
        ang = np.linspace(0, 2 * np.pi, N_FACETS, endpoint=False)
        self._circle = np.stack([np.cos(ang), np.sin(ang)], -1)
        self.new_episode()

    # --- appearance --------------------------------------------------------------------------
    def new_episode(self, n_colors: int = 16) -> None:
        """Draw a new look: robot colours, floor and wall textures, lighting."""
        rng, rnd = self.rng, self.options.randomize
        # The robots are identical machines: one colour per episode, slightly varied per robot.
        if rnd:
            self.robot_colors = np.clip(rng.uniform(20, 235, 3) + rng.normal(0, 12, (n_colors, 3)), 0, 255)
            self.base_color = rng.uniform(10, 70, 3)
            self.light_dir = rng.uniform(-np.pi, np.pi)
            self.gain = rng.uniform(0.6, 1.4)
            self.cast = rng.uniform(0.85, 1.15, 3)
        else:
            self.robot_colors = np.tile([40.0, 90.0, 220.0], (n_colors, 1))
            self.base_color = np.array([25.0, 25.0, 25.0])
            self.light_dir, self.gain, self.cast = 0.6, 1.0, np.ones(3)
        tex = 64
        if rnd:
            c0, c1 = rng.uniform(60, 220, 3), rng.uniform(60, 220, 3)
            checker = (np.add.outer(np.arange(tex) // 16, np.arange(tex) // 16) % 2)[..., None]
            noise = rng.normal(0, rng.uniform(2, 25), (tex, tex, 1))
            self.floor_tex = np.clip(c0 * checker + c1 * (1 - checker) + noise, 0, 255).astype(np.float32)
            wall_w = 720
            stripes = rng.uniform(80, 240, (rng.integers(6, 40), 3))
            idx = (np.arange(wall_w) * len(stripes)) // wall_w
            self.wall_tex = np.clip(stripes[idx] + rng.normal(0, 8, (wall_w, 3)), 0, 255).astype(np.float32)
        else:
            checker = (np.add.outer(np.arange(tex) // 16, np.arange(tex) // 16) % 2)[..., None]
            self.floor_tex = (150.0 + 40.0 * checker * np.ones(3)).astype(np.float32)
            wall_w = 720
            self.wall_tex = np.tile(np.array([[200.0, 200.0, 190.0]], np.float32), (wall_w, 1))
            self.wall_tex[(np.arange(wall_w) // 60) % 2 == 1] = [185.0, 190.0, 200.0]

    # --- one observer -------------------------------------------------------------------------
    def render(self, observer_xy: np.ndarray, observer_yaw: float, others_xy: np.ndarray,
               others_index: np.ndarray | None = None, cameras: list | None = None):
        """Images of every camera of one observer (or of the cameras listed in `cameras`).

        observer_xy [2], observer_yaw (rad) in the world frame; others_xy [M, 2] the
        other robots' positions; others_index [M] their robot indices (for colours,
        id buffers and labels; default 0..M-1).
        Returns (images [K, H, W, 3] uint8 RGB, id_buffers [K, H, W] uint8, labels).
        """
        others_xy = np.asarray(others_xy, float).reshape(-1, 2)
        idx = np.arange(len(others_xy)) if others_index is None else np.asarray(others_index)
        rel_body = rotate(others_xy - np.asarray(observer_xy, float), -observer_yaw)
        dist = np.linalg.norm(rel_body, axis=-1)
        order = np.argsort(-dist)                                             # far to near
        images, ids, labels = [], [], []
        for k in range(len(self.rig.cameras)) if cameras is None else cameras:
            cam = self.rig.cameras[k]
            img = self._background(k, np.asarray(observer_xy, float), observer_yaw)
            idbuf = np.zeros((cam.height_px, cam.width_px), np.uint8)
            drawn = []
            for m in order:
                if dist[m] > MAX_RENDER_DISTANCE_M or dist[m] < 1e-6:
                    continue
                hull = self._draw_robot(img, idbuf, cam, rel_body[m], int(idx[m]))
                if hull is not None:
                    drawn.append((m, hull))
            for m, (box, total, center) in drawn:
                j = int(idx[m])
                vis = np.nonzero(idbuf == (j + 1) % 256)
                vbox = None
                if len(vis[0]):
                    vbox = (int(vis[1].min()), int(vis[0].min()), int(vis[1].max()) + 1, int(vis[0].max()) + 1)
                labels.append(RobotLabel(k, j, center, box, vbox, int(len(vis[0])), total, float(dist[m])))
            images.append(self._finish(img))
            ids.append(idbuf)
        return np.stack(images), np.stack(ids), labels

    def _background(self, k: int, obs_xy: np.ndarray, obs_yaw: float) -> np.ndarray:
        cam = self.rig.cameras[k]
        wall_w = len(self.wall_tex)
        az = self._column_azimuth[k] + np.float32(obs_yaw + np.pi)
        wall = self.wall_tex[(az * (wall_w / (2 * np.pi))).astype(np.int32) % wall_w]      # [W, 3]
        img = np.empty((cam.height_px, cam.width_px, 3), np.float32)
        img[:] = wall
        off = self._floor_offset[k]
        c, s = np.float32(np.cos(obs_yaw)), np.float32(np.sin(obs_yaw))
        scale = np.float32(32.0 / FLOOR_TILE_M)
        tex = len(self.floor_tex)
        tx = np.floor((obs_xy[0] + c * off[..., 0] - s * off[..., 1]) * scale).astype(np.int32) % tex
        ty = np.floor((obs_xy[1] + s * off[..., 0] + c * off[..., 1]) * scale).astype(np.int32) % tex
        fade = self._floor_fade[k]
        # Far floor fades toward the wall colour (haze), so the horizon is soft.
        img[self._floor_row0[k]:] = self.floor_tex[tx, ty] * (1 - fade) + wall * fade
        return img

    def _draw_robot(self, img: np.ndarray, idbuf: np.ndarray, cam, center_body: np.ndarray, j: int):
        r, h = self.robot.diameter_m / 2, self.robot.height_m
        ring = center_body + r * self._circle                                  # [F, 2]
        zs = (0.0, BASE_HEIGHT_FRACTION * h, h)
        pts = np.empty((len(zs) * len(ring), 3))                               # [3F, 3]
        for level, z in enumerate(zs):
            pts[level * len(ring):(level + 1) * len(ring)] = np.column_stack([ring, np.full(len(ring), z)])
        u, v, depth = cam.project(pts)
        if (depth <= 0.05).all():
            return None
        front = depth > 0.05
        # Only points in front of the camera count; a robot straddling the image side is
        # clipped by the image border anyway (the FOV is well under 180 degrees).
        uv = np.stack([u, v], -1)[front]
        # project() puts pixel k's centre at k + 0.5 (the rays of the background and of the
        # stitcher are cast there); OpenCV's drawing puts it at k: without the half-pixel
        # shift every robot was drawn 0.5 px right of and below where it is (a bearing bias
        # of 6 mrad per axis in the cpu profile).
        draw_uv = np.stack([u, v], -1) - 0.5
        hull = cv2.convexHull(np.round(draw_uv[front] * 16).astype(np.int32))
        W, H = cam.width_px, cam.height_px
        x0, y0 = np.floor(uv.min(0)).astype(int)
        x1, y1 = np.ceil(uv.max(0)).astype(int)
        box = (max(0, x0), max(0, y0), min(W, x1), min(H, y1))
        if box[0] >= box[2] or box[1] >= box[3]:
            return None
        cv2.fillConvexPoly(idbuf, hull, (j + 1) % 256, lineType=cv2.LINE_8, shift=4)
        total = int((idbuf == (j + 1) % 256).sum())
        # Shaded facets, visible ones only (normal toward the camera).
        F = len(ring)
        to_cam = cam.mount_xyz_m[:2] - ring
        normals = self._circle
        facing = np.einsum("fc,fc->f", normals, to_cam) > 0
        light = np.array([np.cos(self.light_dir), np.sin(self.light_dir)])
        body_color = self.robot_colors[j % len(self.robot_colors)]
        uv_all = draw_uv.reshape(3, F, 2)
        ok = depth.reshape(3, F) > 0.05
        for f in np.nonzero(facing)[0]:
            g = (f + 1) % F
            shade = 0.55 + 0.45 * max(0.0, float(normals[f] @ light))
            for level, color in ((0, self.base_color), (1, body_color)):
                if not (ok[level, f] and ok[level, g] and ok[level + 1, f] and ok[level + 1, g]):
                    continue
                quad = np.array([uv_all[level, f], uv_all[level, g], uv_all[level + 1, g], uv_all[level + 1, f]])
                cv2.fillConvexPoly(img, np.round(quad * 16).astype(np.int32),
                                   (color * shade).tolist(), lineType=cv2.LINE_AA, shift=4)
        cu, cv_, _ = cam.project(np.array([center_body[0], center_body[1], h / 2]))
        return box, total, (float(cu), float(cv_))

    def _finish(self, img: np.ndarray) -> np.ndarray:
        img *= (self.gain * self.cast).astype(np.float32)
        if self.options.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.options.blur_sigma_px)
        if self.options.noise_std > 0:
            noise = np.empty_like(img)
            cv2.randn(noise, 0.0, float(self.options.noise_std))
            img += noise
        return np.clip(img, 0, 255, out=img).astype(np.uint8)

    def render_swarm(self, pos: np.ndarray, yaw: np.ndarray, cameras: list | None = None):
        """Images of every robot of one simulation: pos [N, 2], yaw [N] (cameras: only these).

        Returns (images [N, K, H, W, 3], id_buffers [N, K, H, W], labels per robot).
        """
        n = len(pos)
        out_img, out_ids, out_lab = [], [], []
        for i in range(n):
            others = np.array([j for j in range(n) if j != i], int)
            img, ids, lab = self.render(pos[i], float(yaw[i]), pos[others], others, cameras)
            out_img.append(img)
            out_ids.append(ids)
            out_lab.append(lab)
        return np.stack(out_img), np.stack(out_ids), out_lab

    def render_swarm_per_camera(self, poses: list) -> tuple[np.ndarray, np.ndarray]:
        """(images [N, K, H, W, 3], id_buffers [N, K, H, W]) of every robot with camera k drawn as
        the swarm was at poses[k] = (pos [N, 2], yaw [N]): free-running cameras, each captured at
        its own time (sim_world.capture_poses)."""
        drawn = [self.render_swarm(pos, yaw, [k])[:2] for k, (pos, yaw) in enumerate(poses)]
        return np.stack([img[:, 0] for img, _ in drawn], 1), np.stack([ids[:, 0] for _, ids in drawn], 1)
