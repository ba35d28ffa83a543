"""Camera models: the four pinhole cameras of a robot and its cylindrical panorama.

Body frame robot_<i>/base_link: x forward, y left, z up (REP 103).
Camera optical frame: z along the optical axis, x right, y down (OpenCV).

Pixel coordinates are continuous: pixel k covers [k, k + 1), its centre is k + 0.5.

Panorama (360 degrees around the robot, unrolled clockwise seen from above):
column coordinate u in [0, width_total) has body azimuth
    az(u) = pi - (u - wrap) * 2 pi / width_core
so the middle column looks forward (az = 0) and the left edge looks backward over
the robot's left side; `wrap` extra columns on each side repeat 360-degree content
so that a robot on the seam appears whole.  Rows form a cylinder with square
pixels: tan(elevation) = (height / 2 - v) / f with f = width_core / (2 pi).
A horizontal span of w columns subtends w * 2 pi / width_core rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import InputError, read_yaml

DEFAULT_RIG_FILE = Path(__file__).resolve().parent.parent / "config" / "cameras.yaml"


def default_rig_file() -> Path:
    """cameras.yaml from the source tree, or from the installed share/ directory."""
    if DEFAULT_RIG_FILE.is_file():
        return DEFAULT_RIG_FILE
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("cbc_sim")) / "config" / "cameras.yaml"
    except Exception:  # not in a ROS environment: report the source path
        return DEFAULT_RIG_FILE


@dataclass
class PinholeCamera:
    name: str
    topic: str
    yaw_rad: float
    mount_xyz_m: np.ndarray
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, down, forward) unit vectors of the optical frame, in the body frame."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return np.array([s, -c, 0.0]), np.array([0.0, 0.0, -1.0]), np.array([c, s, 0.0])

    def project(self, points_body: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Body-frame points [..., 3] -> (u [...], v [...], depth_m [...]); depth <= 0 is behind."""
        right, down, fwd = self.axes()
        d = np.asarray(points_body, float) - self.mount_xyz_m
        z = d @ fwd
        zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
        return self.fx_px * (d @ right) / zs + self.cx_px, self.fy_px * (d @ down) / zs + self.cy_px, z

    def pixel_rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit rays [..., 3] in the body frame through pixel coordinates (u, v)."""
        right, down, fwd = self.axes()
        x = (np.asarray(u, float) - self.cx_px) / self.fx_px
        y = (np.asarray(v, float) - self.cy_px) / self.fy_px
        ray = x[..., None] * right + y[..., None] * down + fwd
        return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


@dataclass
class Panorama:
    width_core_px: int
    height_px: int
    wrap_px: int

    @property
    def width_px(self) -> int:
        return self.width_core_px + 2 * self.wrap_px

    @property
    def focal_px(self) -> float:
        return self.width_core_px / (2.0 * np.pi)

    @property
    def rad_per_px(self) -> float:
        return 2.0 * np.pi / self.width_core_px

    def azimuth(self, u: np.ndarray) -> np.ndarray:
        """Body azimuth (rad, counter-clockwise from x) of panorama column coordinate u."""
        return np.pi - (np.asarray(u, float) - self.wrap_px) * self.rad_per_px

    def column(self, azimuth_rad: np.ndarray) -> np.ndarray:
        """Column coordinate in the core range [wrap, wrap + width_core) of an azimuth."""
        a = np.mod(np.pi - np.asarray(azimuth_rad, float), 2.0 * np.pi)
        return a / self.rad_per_px + self.wrap_px

    def elevation(self, v: np.ndarray) -> np.ndarray:
        return np.arctan((self.height_px / 2.0 - np.asarray(v, float)) / self.focal_px)

    def row(self, elevation_rad: np.ndarray) -> np.ndarray:
        return self.height_px / 2.0 - self.focal_px * np.tan(np.asarray(elevation_rad, float))

    def bearing(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit body-frame direction [..., 3] of panorama pixel coordinates (u, v)."""
        return unit_direction(self.azimuth(u), self.elevation(v))

    def pixel(self, direction_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of body-frame directions [..., 3] (u in the core range)."""
        d = np.asarray(direction_body, float)
        az = np.arctan2(d[..., 1], d[..., 0])
        el = np.arctan2(d[..., 2], np.linalg.norm(d[..., :2], axis=-1))
        return self.column(az), self.row(el)

    def angle_of_width(self, width_px: np.ndarray) -> np.ndarray:
        """Horizontal angle (rad) subtended by a span of `width_px` columns."""
        return np.asarray(width_px, float) * self.rad_per_px


def unit_direction(azimuth_rad: np.ndarray, elevation_rad: np.ndarray) -> np.ndarray:
    """Unit body-frame direction [..., 3] of an azimuth (counter-clockwise from x) and elevation."""
    az, el = np.asarray(azimuth_rad, float), np.asarray(elevation_rad, float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def subtended_angle_rad(distance_m: np.ndarray, diameter_m: float) -> np.ndarray:
    """Horizontal angle (rad) a vertical cylinder of `diameter_m` subtends at horizontal
    `distance_m` from the viewer: 2 asin((l / 2) / d), pi when the viewer is inside it."""
    d = np.maximum(np.asarray(distance_m, float), 1e-9)
    return 2.0 * np.arcsin(np.clip(0.5 * diameter_m / d, 0.0, 1.0))


def subtended_distance_m(angle_rad: np.ndarray, diameter_m: float) -> np.ndarray:
    """The inverse of subtended_angle_rad: the horizontal distance (m) at which a vertical
    cylinder of `diameter_m` subtends `angle_rad`, (l / 2) / sin(angle / 2)."""
    return 0.5 * diameter_m / np.sin(0.5 * np.asarray(angle_rad, float))


@dataclass
class CameraRig:
    cameras: list
    panorama: Panorama
    attention_size: tuple          # (height_px, width_px) of the attention-net input
    profile: str
    source: Path = field(default=DEFAULT_RIG_FILE)

    @property
    def camera_height_m(self) -> float:
        return float(self.cameras[0].mount_xyz_m[2])


def _num(path: Path, where: str, value, positive: bool = True) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(path, where, f"expected a number, got {value!r}") from None
    if not np.isfinite(x) or (positive and x <= 0):
        raise InputError(path, where, f"expected a {'positive ' if positive else ''}finite number, got {value!r}")
    return x


def load_rig(path: Path | str | None = None, profile: str = "cpu") -> CameraRig:
    """Read the camera YAML for one profile; every problem names the file and the field."""
    path = Path(path) if path else default_rig_file()
    doc = read_yaml(path, "camera file")
    if not isinstance(doc, dict):
        raise InputError(path, None, "expected a mapping with 'profiles' and 'cameras'")
    profiles = doc.get("profiles") or {}
    if profile not in profiles:
        raise InputError(path, "profiles", f"no profile {profile!r} (has: {', '.join(profiles) or 'none'})")
    prof = profiles[profile]
    try:
        base = dict(prof["intrinsics"])
        pano_doc = dict(prof["panorama"])
        att_doc = dict(prof["attention_input"])
    except (KeyError, TypeError) as exc:
        raise InputError(path, f"profiles.{profile}", f"missing section {exc}") from None
    cams_doc = doc.get("cameras")
    if not isinstance(cams_doc, list) or not cams_doc:
        raise InputError(path, "cameras", "expected a non-empty list of cameras")
    cams = []
    for k, c in enumerate(cams_doc):
        where = f"cameras[{k}]"
        if not isinstance(c, dict):
            raise InputError(path, where, "expected a mapping")
        intr = {**base, **(c.get("intrinsics") or {})}
        mount = c.get("mount_xyz_m", [0.0, 0.0, 0.2])
        if not (isinstance(mount, list) and len(mount) == 3):
            raise InputError(path, f"{where}.mount_xyz_m", f"expected [x, y, z] in m, got {mount!r}")
        cams.append(PinholeCamera(
            name=str(c.get("name", f"camera_{k}")), topic=str(c.get("topic", f"camera_{k}/image_raw")),
            yaw_rad=np.deg2rad(_num(path, f"{where}.yaw_deg", c.get("yaw_deg"), positive=False)),
            mount_xyz_m=np.array([_num(path, f"{where}.mount_xyz_m", m, positive=False) for m in mount]),
            width_px=int(_num(path, f"{where}.intrinsics.width_px", intr.get("width_px"))),
            height_px=int(_num(path, f"{where}.intrinsics.height_px", intr.get("height_px"))),
            fx_px=_num(path, f"{where}.intrinsics.fx_px", intr.get("fx_px")),
            fy_px=_num(path, f"{where}.intrinsics.fy_px", intr.get("fy_px")),
            cx_px=_num(path, f"{where}.intrinsics.cx_px", intr.get("cx_px")),
            cy_px=_num(path, f"{where}.intrinsics.cy_px", intr.get("cy_px"))))
    pano = Panorama(int(_num(path, f"profiles.{profile}.panorama.width_px", pano_doc.get("width_px"))),
                    int(_num(path, f"profiles.{profile}.panorama.height_px", pano_doc.get("height_px"))),
                    int(_num(path, f"profiles.{profile}.panorama.wrap_px", pano_doc.get("wrap_px", 0), positive=False)))
    att = (int(_num(path, f"profiles.{profile}.attention_input.height_px", att_doc.get("height_px"))),
           int(_num(path, f"profiles.{profile}.attention_input.width_px", att_doc.get("width_px"))))
    return CameraRig(cams, pano, att, profile, path)


def rig_profiles(path: Path | str | None = None) -> list:
    path = Path(path) if path else default_rig_file()
    return list((yaml.safe_load(path.read_text()) or {}).get("profiles", {}))
