"""Rendered, stitched training scenes with true boxes: what the detector learns from.

Each scene: a random state of the two_groups or flocking world (random seed), one
observer's four camera frames with domain randomisation (colours, textures, lighting,
noise, blur), stitched into the panorama, and the true box of every visible robot
from the stitched id buffer (one box per connected visible part, so a robot cut by
the seam or shown twice in the wrap columns gets a box for each visible copy).

Beside each box, the width in panorama pixels that the robot's diameter subtends
(cbc_sim.camera.subtended_angle_rad) when the box shows the whole robot, NaN when another
robot hides part of it or the panorama edge cuts it.  A box is the pixel extent of the
rasterised silhouette, on average 0.6-0.9 px wider than that (a robot alone at 0.5-3 m,
nominal look); the PLKF needs the physical width, so the width calibration fits to it.
"""

from __future__ import annotations

import cv2
import numpy as np

from cbc_sim.camera import CameraRig, subtended_angle_rad
from cbc_sim.graphs import hidden_by_nearer
from cbc_sim.kinematics import rotate
from cbc_sim.params import SimParams
from cbc_sim.render import Renderer, RenderOptions
from cbc_sim.scenarios import make_swarm

from .stitch import Stitcher

MIN_VISIBLE_PX = 10


def boxes_from_ids(id_panorama: np.ndarray, min_pixels: int = MIN_VISIBLE_PX) -> tuple[np.ndarray, np.ndarray]:
    """(boxes [K, 4] (u0, v0, u1, v1) px, robot index [K]) from a stitched id buffer."""
    boxes, owners = [], []
    for rid in np.unique(id_panorama):
        if rid == 0:
            continue
        n, _, stats, _ = cv2.connectedComponentsWithStats((id_panorama == rid).astype(np.uint8), connectivity=8)
        for k in range(1, n):
            x, y, w, h, area = stats[k]
            if area >= min_pixels:
                boxes.append((x, y, x + w, y + h))
                owners.append(int(rid) - 1)
    return np.array(boxes, float).reshape(-1, 4), np.array(owners, int)


CLOSE_SCENE_FRACTION = 0.3
CLOSE_RANGE_M = (0.32, 0.7)     # centre distance; 0.3 m is contact


def whole_robot_widths_px(panorama, boxes: np.ndarray, owners: np.ndarray, rel_xy: np.ndarray,
                          diameter_m: float) -> np.ndarray:
    """Width [K] (px) that each box's robot subtends, NaN where the box cannot show all of it.

    rel_xy [M, 2]: every other robot's position relative to the observer (m), owners index
    it.  A robot is partly hidden when a nearer one's angular extent overlaps its own."""
    rel_xy = np.asarray(rel_xy, float).reshape(-1, 2)
    dist = np.linalg.norm(rel_xy, axis=1)
    observer_first = np.vstack([np.zeros((1, 2)), rel_xy])[None]             # [1, 1 + M, 2]
    hidden = hidden_by_nearer(observer_first, np.ones((1, len(rel_xy) + 1), bool), diameter_m, True)[0, 0, 1:]
    widths = subtended_angle_rad(dist[owners], diameter_m) / panorama.rad_per_px
    cut = (boxes[:, 0] <= 0) | (boxes[:, 2] >= panorama.width_px)
    return np.where(hidden[owners] | cut, np.nan, widths)


def random_scenes(rig: CameraRig, n: int, seed: int, randomize: bool = True):
    """Yield (panorama uint8 [H, W, 3], boxes [K, 4], whole-robot widths [K] px or NaN) for n
    scenes (the widths: see whole_robot_widths_px)."""
    rng = np.random.default_rng(seed)
    stitcher = Stitcher(rig)
    renderer = Renderer(rig, SimParams().robot, seed,
                        RenderOptions(randomize=randomize, noise_std=0.0, blur_sigma_px=0.0))
    for k in range(n):
        sim = SimParams()
        sim.scenario.name = "two_groups" if rng.random() < 0.5 else "flocking"
        if sim.scenario.name == "flocking":
            sim.scenario.min_agents, sim.scenario.max_agents = 3, 9
            sim.scenario.area_m = float(rng.uniform(2.5, 6.0))
        swarm = make_swarm(sim.validate(), 1, np.random.default_rng([seed, k]))
        for _ in range(int(rng.integers(0, 90))):          # let the swarm move a little
            cmd, _ = swarm.expert_command()
            swarm.step(cmd)
        present = np.nonzero(swarm.mask[0])[0]
        i = int(rng.choice(present))
        others = np.array([j for j in present if j != i])
        if rng.random() < CLOSE_SCENE_FRACTION:
            # Closed-loop runs bring robots nearly into contact, where a robot overflows the
            # panorama's height; the swarm's own states rarely show that, so place one there.
            d, az = rng.uniform(CLOSE_RANGE_M[0], CLOSE_RANGE_M[1]), rng.uniform(-np.pi, np.pi)
            swarm.pos[0, int(rng.choice(others))] = swarm.pos[0, i] + d * np.array([np.cos(az), np.sin(az)])
        if k % 8 == 0:
            renderer.new_episode()
        renderer.options.noise_std = float(rng.uniform(0, 8)) if randomize else 0.0
        renderer.options.blur_sigma_px = float(rng.choice([0.0, 0.0, 0.6, 1.0])) if randomize else 0.0
        frames, ids, _ = renderer.render(swarm.pos[0, i], float(swarm.yaw[0, i]), swarm.pos[0, others], others)
        pano, _ = stitcher.stitch(list(frames))
        boxes, owners = boxes_from_ids(stitcher.stitch_ids(ids))
        rel_xy = rotate(swarm.pos[0, others] - swarm.pos[0, i], -float(swarm.yaw[0, i]))
        # owners are robot indices; rel_xy follows `others`, which is sorted
        yield pano, boxes, whole_robot_widths_px(rig.panorama, boxes, np.searchsorted(others, owners), rel_xy,
                                                 renderer.robot.diameter_m)
