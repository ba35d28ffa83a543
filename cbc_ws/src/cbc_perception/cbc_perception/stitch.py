"""Stitching four fixed cameras into one cylindrical panorama with a precomputed remap.

Built once from the camera rig (intrinsics and mounting, cbc_sim/config/cameras.yaml):
for every output pixel, the body-frame ray of the panorama geometry (cbc_sim.camera.Panorama)
is sent to the camera whose optical axis is nearest in yaw and projected into it; the
source pixel indexes the four frames stacked vertically (frame k occupies rows
k*H .. k*H+H-1).  Output pixels no camera sees stay black.  Per frame it is then one
`cv2.remap` (bilinear, fixed-point maps).  The panorama carries `wrap` extra columns of
360-degree content on each side, so a robot on the seam appears whole.

The attention-net input is a second, smaller output over the same angles: its pixel
(u, v) is the panorama's continuous coordinate (u * sx, v * sy) with sx = W / w,
sy = H / h.  The frames are first downscaled with INTER_AREA by the integer factor
that brings them nearest that resolution (no aliasing from sampling full-size frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cbc_sim.camera import CameraRig
from cbc_sim.errors import InputError


@dataclass
class Remap:
    map1: np.ndarray
    map2: np.ndarray
    size: tuple               # (height, width) of the output
    frame_scale: int          # input frames are downscaled by this integer factor first
    camera_of_column: np.ndarray   # [width] camera index seen at the horizon row

    def apply(self, stacked: np.ndarray) -> np.ndarray:
        return cv2.remap(stacked, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def camera_of_bearing(rig: CameraRig, bearings: np.ndarray) -> np.ndarray:
    """Index of the camera whose frame the panorama shows in each body-frame direction [..., 3]:
    the one whose optical axis is nearest."""
    axes = np.stack([c.axes()[2] for c in rig.cameras])                     # [K, 3] optical axes
    return np.argmax(np.asarray(bearings, float) @ axes.T, axis=-1)


def sides_capture_stamps_ns(rig: CameraRig, left_bearings: np.ndarray, right_bearings: np.ndarray,
                            camera_stamps_ns: np.ndarray) -> np.ndarray:
    """When each robot seen between its side directions left_bearings / right_bearings [K, 3]
    (body frame) was captured, from the stamps of the frames the panorama was made of
    (camera_stamps_ns [n_cameras]): the mean of the stamps of the cameras its two sides lie in.
    Inside one camera that is the camera's stamp.  A robot across the seam of two frames of
    different times has each side drawn when its camera saw it, so its centre (the mean of the
    sides' azimuths) is where the robot was at the mean of the two times."""
    stamps = np.asarray(camera_stamps_ns, np.int64)
    return (stamps[camera_of_bearing(rig, left_bearings)] + stamps[camera_of_bearing(rig, right_bearings)]) // 2


def box_side_bearings(rig: CameraRig, boxes_px: np.ndarray, outside_px: float = -0.5) -> tuple[np.ndarray, np.ndarray]:
    """(left [K, 3], right [K, 3]): body-frame directions of each panorama box's [K, 4] (u0, v0,
    u1, v1 px) left and right side edges, at the box's middle row, outside_px beyond them (the
    default, half a pixel inside, puts a side on a column border in the box's own camera)."""
    boxes = np.asarray(boxes_px, float).reshape(-1, 4)
    v = (boxes[:, 1] + boxes[:, 3]) / 2
    return (rig.panorama.bearing(boxes[:, 0] - outside_px, v),
            rig.panorama.bearing(boxes[:, 2] + outside_px, v))


def box_capture_stamps_ns(rig: CameraRig, boxes_px: np.ndarray, camera_stamps_ns: np.ndarray) -> np.ndarray:
    """When each panorama box [K, 4] (u0, v0, u1, v1 px) was captured: the mean of the stamps of
    the cameras its two side edges lie in (sides_capture_stamps_ns).  On flocking runs with
    free-running simulated cameras (cameras a quarter period apart; 23% of the boxes across a
    seam) that took the seam boxes' position NEES from 8.3 to 3.4 against the box centre's
    camera alone (1.4 off the seams).  The box's width also changes by the rotation between the
    two captures (box_capture_gaps_ns; detector.panorama_measurements takes such a box's field
    angle from its height)."""
    return sides_capture_stamps_ns(rig, *box_side_bearings(rig, boxes_px), camera_stamps_ns)


def box_side_cameras(rig: CameraRig, boxes_px: np.ndarray, margin_px: float = 2.0) -> tuple[np.ndarray, ...]:
    """(left, right, beyond left, beyond right) [K] each: the camera that shows each panorama
    box's [K, 4] left and right side edges, and the one that shows the column margin_px beyond
    each."""
    cameras = lambda bearings: camera_of_bearing(rig, bearings)
    return tuple(map(cameras, box_side_bearings(rig, boxes_px) + box_side_bearings(rig, boxes_px, margin_px)))


def box_seams(rig: CameraRig, boxes_px: np.ndarray, margin_px: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(across [K], left [K], right [K]) bool: whether each panorama box lies across the seam of
    two cameras, and whether its left or right side ends at one (within margin_px)."""
    left, right, beyond_left, beyond_right = box_side_cameras(rig, boxes_px, margin_px)
    return left != right, beyond_left != left, beyond_right != right


def box_capture_gaps_ns(rig: CameraRig, boxes_px: np.ndarray, camera_stamps_ns: np.ndarray,
                        margin_px: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(across [K], left [K], right [K]) ns: how far apart the frames that show each panorama
    box's two side edges were captured (0 inside one camera, and across every seam of cameras
    triggered together), and how far apart those of its left and of its right side edge and of
    the column margin_px beyond it (a box ending at the seam of two frames of different times)."""
    stamps = np.asarray(camera_stamps_ns, np.int64)
    left, right, beyond_left, beyond_right = (stamps[c] for c in box_side_cameras(rig, boxes_px, margin_px))
    return np.abs(left - right), np.abs(beyond_left - left), np.abs(beyond_right - right)


@dataclass(frozen=True)
class CameraCaptures:
    """When the frames of one panorama were captured: stamps_ns [n_cameras], in the order of
    rig.cameras (cbc_msgs/CameraStamps)."""
    rig: CameraRig
    stamps_ns: np.ndarray

    def box_stamps_ns(self, boxes_px: np.ndarray) -> np.ndarray:
        """[K]: box_capture_stamps_ns."""
        return box_capture_stamps_ns(self.rig, boxes_px, self.stamps_ns)

    def box_gaps_s(self, boxes_px: np.ndarray, margin_px: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(across [K], left [K], right [K]) s: box_capture_gaps_ns."""
        return tuple(1e-9 * gaps for gaps in box_capture_gaps_ns(self.rig, boxes_px, self.stamps_ns, margin_px))

    def box_seams(self, boxes_px: np.ndarray, margin_px: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(across [K], left [K], right [K]) bool: box_seams, whatever the stamps."""
        return box_seams(self.rig, boxes_px, margin_px)

    def seams_apart(self, min_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(u [S] px, gap [S] s): the panorama columns of the seams between two frames captured
        more than min_gap_s apart, and how far apart (seam_columns)."""
        u, left, right = seam_columns(self.rig)
        stamps = np.asarray(self.stamps_ns, np.int64)
        gap_s = 1e-9 * np.abs(stamps[left] - stamps[right])
        apart = gap_s > min_gap_s
        return u[apart], gap_s[apart]


def seam_columns(rig: CameraRig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u [S] px, left camera [S], right camera [S]): where, along the panorama's horizon row
    (wrap copies included), the camera it shows changes, at a column border."""
    pano = rig.panorama
    borders = np.arange(1, pano.width_px)
    cameras = camera_of_bearing(rig, pano.bearing(np.arange(pano.width_px) + 0.5, np.full(pano.width_px,
                                                                                            pano.height_px / 2)))
    change = cameras[1:] != cameras[:-1]
    return borders[change].astype(float), cameras[:-1][change], cameras[1:][change]


def panorama_sources(rig: CameraRig, rays: np.ndarray) -> tuple[np.ndarray, list]:
    """Where the panorama takes each body-frame ray [..., 3] from: (camera index [...], and per
    camera k the (u px, v px, seen) [n_k] of the rays it shows, seen False where the ray falls
    outside its image).  build_remap and seen_rows share it."""
    best = camera_of_bearing(rig, rays)
    sources = []
    for k, cam in enumerate(rig.cameras):
        cu, cv_, depth = cam.project(cam.mount_xyz_m + rays[best == k])
        sources.append((cu, cv_, (depth > 0) & (cu >= 0) & (cu < cam.width_px) & (cv_ >= 0) & (cv_ < cam.height_px)))
    return best, sources


def seen_rows(rig: CameraRig) -> tuple[np.ndarray, np.ndarray]:
    """(first [W], end [W]) px: the rows of each panorama column that a camera sees, from the
    first to one past the last (rows outside stay black).  A pinhole camera sees less of the
    cylinder towards its image's sides: on the cpu rig (frames 192 x 96, 90 degrees wide) a
    column on a seam shows rows 13-82 of 96, so the bottom of a robot nearer than about 0.6 m is
    cut there, and the box's height no longer holds its range (detector.HeightCue)."""
    pano = rig.panorama
    v, u = np.mgrid[0:pano.height_px, 0:pano.width_px].astype(np.float64) + 0.5
    best, sources = panorama_sources(rig, pano.bearing(u, v))
    seen = np.zeros(best.shape, bool)
    for k, (_, _, ok) in enumerate(sources):
        seen[best == k] = ok
    first = np.argmax(seen, axis=0)
    end = pano.height_px - np.argmax(seen[::-1], axis=0)
    none = ~seen.any(axis=0)
    return np.where(none, pano.height_px, first), np.where(none, 0, end)


def build_remap(rig: CameraRig, size: tuple | None = None) -> Remap:
    """Remap of the panorama (size None) or of a (height, width) view over the same angles."""
    pano = rig.panorama
    cam0 = rig.cameras[0]
    if any((c.width_px, c.height_px) != (cam0.width_px, cam0.height_px) for c in rig.cameras):
        raise InputError(rig.source, "cameras", "all cameras must share one image size to be stacked")
    H, W = pano.height_px, pano.width_px
    h, w = size or (H, W)
    sx, sy = W / w, H / h
    scale = max(1, int(round(min(sx, sy)))) if size else 1
    v, u = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    best, sources = panorama_sources(rig, pano.bearing(u * sx, v * sy))
    map_x = np.full((h, w), -1.0, np.float32)
    map_y = np.full((h, w), -1.0, np.float32)
    for k, (cam, (cu, cv_, ok)) in enumerate(zip(rig.cameras, sources)):
        sel = best == k
        map_x[sel] = np.where(ok, cu / scale - 0.5, -1.0)
        map_y[sel] = np.where(ok, cv_ / scale - 0.5 + k * (cam.height_px // scale), -1.0)
    m1, m2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    return Remap(m1, m2, (h, w), scale, best[h // 2])


class Stitcher:
    """Four camera frames -> (panorama, attention input), both RGB uint8."""

    def __init__(self, rig: CameraRig) -> None:
        self.rig = rig
        cam = rig.cameras[0]
        self.frame_shape = (cam.height_px, cam.width_px)
        self.panorama_map = build_remap(rig)
        self.attention_map = build_remap(rig, rig.attention_size)

    def check(self, frames) -> None:
        if len(frames) != len(self.rig.cameras):
            raise InputError("frames", "count", f"expected {len(self.rig.cameras)} frames, got {len(frames)}")
        for k, f in enumerate(frames):
            if f.shape[:2] != self.frame_shape or f.ndim != 3 or f.shape[2] != 3:
                raise InputError(f"camera_{k}", "size", f"expected {self.frame_shape[1]}x{self.frame_shape[0]} rgb8, "
                                 f"got {f.shape[1]}x{f.shape[0]}" + ("" if f.ndim == 3 else " (not 3 channels)"))

    def stitch(self, frames) -> tuple[np.ndarray, np.ndarray]:
        self.check(frames)
        stacked = np.concatenate(frames, axis=0)
        panorama = self.panorama_map.apply(stacked)
        s = self.attention_map.frame_scale
        small = stacked if s == 1 else cv2.resize(stacked, (stacked.shape[1] // s, stacked.shape[0] // s),
                                                  interpolation=cv2.INTER_AREA)
        return panorama, self.attention_map.apply(small)

    def stitch_ids(self, id_frames) -> np.ndarray:
        """Panorama of the renderer's id buffers (nearest, so ids stay ids)."""
        stacked = np.concatenate(list(id_frames), axis=0)
        return cv2.remap(stacked, self.panorama_map.map1, self.panorama_map.map2, cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT)
