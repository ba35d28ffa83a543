"""A small one-class robot detector in plain torch (CenterNet-style, no NMS, no torchvision).

Network: a strided conv backbone (stride 8) with upsampling steps back to the output
stride (2 in the cpu profile; 4 in the paper profile and in detectors trained before it
was a setting), each fused with the backbone's features at that scale, and three 1x1
heads: a centre heatmap (sigmoid), the box size (w, h in input pixels, log-encoded) and
the sub-cell centre offset.  Any input size that is a multiple of 8 works; the ONNX
export fixes one (static shape).  Why stride 2 in the cpu profile: at stride 4 the
detector found 20% of the boxes under 6 px wide (far robots) and 65% of those 6-10 px
wide, nearly all of the misses being boxes placed 1-2 px off (IoU 0.1-0.5), while every
box over 16 px was found; at stride 2, 55% and 93% (mAP@0.5 0.759 -> 0.920).
Labels: a Gaussian at each box centre on the output grid (sigma from the box size),
size and offset at the centre cell.  Loss: CenterNet's focal loss on the heatmap,
L1 on size and offset at the centres.
Decoding (numpy, outside the graph): 3x3 local maxima of the heatmap above a score
threshold, top-K.  Boxes are in panorama pixels.  Before measuring, a robot's second boxes
(the copy the panorama's wrap margin shows, a second peak inside its box) are dropped
(drop_duplicate_boxes), and so are narrow boxes on a piece of a robot (drop_fragments).
From a box to the PLKF's measurement: the unit bearing is the panorama direction of
the box centre (cbc_sim.camera.Panorama.bearing) and the field angle the horizontal
angle the box spans (width x 2 pi / width_core), i.e. the angle the robot's diameter
subtends on the cylinder.
Width calibration: a detector's size head can be biased where its training looks differ
from the ones it runs on (the demo's small detector, 1000 scenes x 5 epochs, drew robots
0.6-1 m away 17-23% too wide on the simulator's nominal look, so the PLKF put them 15%
too close and the cloned swarm kept 20% too far apart), and its labels, pixel extents of
the rasterised silhouette, are themselves 0.6-0.9 px wider than the robot (8 mrad of
field angle, 8% of range at 2.5-3 m).  `fit_width_calibration` fits the median
physical/predicted width ratio per predicted-width bin on held-out scenes of the
deployment look (physical: the width the robot's diameter subtends, for boxes of whole
robots; scenes.whole_robot_widths_px); `calibrate_box_widths` applies it (centre kept)
before any measurement.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cbc_sim.camera import subtended_angle_rad, subtended_distance_m, unit_direction

if TYPE_CHECKING:
    from .stitch import CameraCaptures


@dataclass
class DetectorConfig:
    width: int = 16                 # channels of the first stage (x2, x4 deeper)
    input_height: int = 96          # panorama rows fed to the net (resized when different)
    input_width: int = 544
    lr: float = 2e-3
    batch_size: int = 16
    epochs: int = 12
    seed: int = 0
    score_threshold: float = 0.3
    max_detections: int = 16
    output_stride: int = 4          # input pixels per output cell: 2 or 4 (the cpu profile sets 2)

    @staticmethod
    def profile(name: str) -> "DetectorConfig":
        if name == "cpu":
            return DetectorConfig(output_stride=2)
        if name == "paper":         # 4 x 320x640 rig: detect on the panorama at half size
            # 1056 px for 360 deg: a robot spans 1.9x the pixels it does in the cpu profile's
            # 544, so stride 4 here resolves what stride 2 does there; stride 2 at this size
            # ran 3.2x slower (52 ms, memory-bound at 110 GFLOP/s).
            return DetectorConfig(width=24, input_height=160, input_width=1056, output_stride=4)
        raise ValueError(f"unknown detector profile {name!r} (cpu | paper)")

    def to_dict(self) -> dict:
        return asdict(self)


def build_net(config: DetectorConfig):
    import torch
    import torch.nn as nn

    def block(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    w = config.width
    if config.output_stride not in (2, 4):
        raise ValueError(f"DetectorConfig.output_stride must be 2 or 4, got {config.output_stride!r}")
    fine = config.output_stride == 2
    head_ch = w if fine else 2 * w

    class CenterDetector(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.stem = nn.Sequential(block(3, w, 2), block(w, w))                 # /2
            self.s4 = nn.Sequential(block(w, 2 * w, 2), block(2 * w, 2 * w))      # /4
            self.s8 = nn.Sequential(block(2 * w, 4 * w, 2), block(4 * w, 4 * w), block(4 * w, 4 * w))   # /8
            self.up = nn.Upsample(scale_factor=2, mode="nearest")
            self.fuse = block(6 * w, 2 * w)                                        # /4
            if fine:
                self.fuse2 = block(3 * w, w)                                       # /2
            self.heat = nn.Sequential(block(head_ch, head_ch), nn.Conv2d(head_ch, 1, 1))
            self.box = nn.Sequential(block(head_ch, head_ch), nn.Conv2d(head_ch, 4, 1))
            self.heat[-1].bias.data.fill_(-2.19)        # start at p = 0.1 (CenterNet)

        def forward(self, x):
            """x [B, 3, H, W] uint8-range floats -> [B, 5, H/s, W/s] (s = output stride):
            heat logit, log w, log h, dx, dy."""
            f2 = self.stem(x / 255.0)
            f4 = self.s4(f2)
            f = self.fuse(torch.cat([f4, self.up(self.s8(f4))], 1))
            if fine:
                f = self.fuse2(torch.cat([f2, self.up(f)], 1))
            return torch.cat([self.heat(f), self.box(f)], 1)

    return CenterDetector()


def encode_targets(boxes_list: list, out_h: int, out_w: int, stride: int) -> np.ndarray:
    """[B, 6, h, w]: heatmap, log w, log h, dx, dy, centre mask (boxes in input pixels,
    `stride` input pixels per output cell)."""
    t = np.zeros((len(boxes_list), 6, out_h, out_w), np.float32)
    yy, xx = np.mgrid[0:out_h, 0:out_w]
    for b, boxes in enumerate(boxes_list):
        for u0, v0, u1, v1 in boxes:
            cx, cy = (u0 + u1) / 2 / stride, (v0 + v1) / 2 / stride
            ix, iy = int(np.clip(cx, 0, out_w - 1)), int(np.clip(cy, 0, out_h - 1))
            bw, bh = max(u1 - u0, 1.0), max(v1 - v0, 1.0)
            sigma = max(0.5, min(bw, bh) / stride / 3.0)
            g = np.exp(-((xx - ix) ** 2 + (yy - iy) ** 2) / (2 * sigma ** 2))
            t[b, 0] = np.maximum(t[b, 0], g)
            t[b, 1:5, iy, ix] = [np.log(bw), np.log(bh), cx - ix, cy - iy]
            t[b, 5, iy, ix] = 1.0
    return t


def detector_loss(out, target):
    """CenterNet focal loss (alpha 2, beta 4) + L1 on size/offset at centres."""
    import torch
    heat = torch.sigmoid(out[:, 0]).clamp(1e-4, 1 - 1e-4)
    gt, centre = target[:, 0], target[:, 5]
    pos = -((1 - heat) ** 2) * torch.log(heat) * centre
    neg = -((1 - gt) ** 4) * (heat ** 2) * torch.log(1 - heat) * (1 - centre)
    n = centre.sum().clamp_min(1.0)
    focal = (pos.sum() + neg.sum()) / n
    reg = (torch.abs(out[:, 1:5] - target[:, 1:5]) * centre[:, None]).sum() / n
    return focal + reg, {"focal": float(focal.detach()), "reg": float(reg.detach())}


def decode(raw: np.ndarray, score_threshold: float, max_detections: int, stride: int) -> list:
    """raw [B, 5, h, w] (network output, `stride` input px per cell) -> per image
    (boxes [K, 4] input px, scores [K])."""
    out = []
    heat = 1.0 / (1.0 + np.exp(-raw[:, 0]))
    for b in range(raw.shape[0]):
        h = heat[b]
        padded = np.pad(h, 1, constant_values=0)
        windows = np.lib.stride_tricks.sliding_window_view(padded, (3, 3))
        peaks = (h >= windows.max(axis=(-1, -2))) & (h >= score_threshold)
        ys, xs = np.nonzero(peaks)
        scores = h[ys, xs]
        order = np.argsort(-scores)[:max_detections]
        ys, xs, scores = ys[order], xs[order], scores[order]
        bw, bh = np.exp(raw[b, 1, ys, xs]), np.exp(raw[b, 2, ys, xs])
        cx, cy = (xs + raw[b, 3, ys, xs]) * stride, (ys + raw[b, 4, ys, xs]) * stride
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], -1).reshape(-1, 4)
        out.append((boxes, scores))
    return out


def wrap_shifts(panorama) -> tuple:
    """Horizontal shifts (px) under which two boxes of one panorama can show the same view:
    none, and the core width both ways when the panorama has wrap columns."""
    return (0.0, panorama.width_core_px, -panorama.width_core_px) if panorama.wrap_px else (0.0,)


def x_overlap_px(a: np.ndarray, b: np.ndarray, shifts: tuple) -> float:
    """Largest horizontal overlap (px; negative: the gap between them) of boxes a and b [4]
    when b is shifted by each of `shifts` px (the panorama's core width: its wrap copies)."""
    return max(min(a[2], b[2] + s) - max(a[0], b[0] + s) for s in shifts)


def drop_duplicate_boxes(boxes: np.ndarray, scores: np.ndarray, panorama,
                         min_overlap: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """One box per robot view: (boxes [K, 4], scores [K]) in panorama px, second boxes of a
    robot dropped.

    Two ways one robot gets two boxes:
    - wrap copies: the panorama repeats `wrap_px` columns at each end so that a robot on the
      seam is seen whole at least once; it is then seen twice, and one copy is often cut by
      the image edge (on the simulator 10% of the robots seen within 3 m had such a second
      box, cbc bench plkf);
    - double peaks: decoding takes every local maximum of the heatmap (no NMS), and now and
      then a robot has a second, narrower box inside its own (7 of 22136 boxes in 2 x 20 s
      of cbc bench plkf's episodes, reading the robot 4-45% too far; the two at 0.9 m put
      the PLKF 0.67 m off).
    A narrow box measures a robot too far away.  Of two boxes where the narrower lies at
    least `min_overlap` (of its area) inside the wider, as they are or once shifted by the
    core width, the wider is kept, then the higher-scored.  A second robot's box cannot lie
    inside a first one's: on flat ground the farther robot's image is no taller than the
    nearer's, and the nearer one hides it wherever they overlap.
    """
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    scores = np.asarray(scores, float).reshape(-1)
    if len(boxes) < 2:
        return boxes, scores
    shifts = wrap_shifts(panorama)
    width, height = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    order = np.lexsort((-scores, -width))                  # widest first, then best score
    keep = np.ones(len(boxes), bool)
    for rank, a in enumerate(order):
        if not keep[a]:
            continue
        for b in order[rank + 1:]:
            ix = x_overlap_px(boxes[a], boxes[b], shifts)
            iy = min(boxes[a, 3], boxes[b, 3]) - max(boxes[a, 1], boxes[b, 1])
            if ix > 0 and iy > 0 and ix * iy >= min_overlap * width[b] * height[b]:
                keep[b] = False
    return boxes[keep], scores[keep]


FRAGMENT_ASPECT = 0.7      # width / height under which a box beside another box (or cut by the edge) is a piece
FRAGMENT_TOUCH_PX = 2.0    # how close (px) a piece lies to the box of the rest of its robot
FRAGMENT_TALL_PX = 12.0    # a narrow box this tall (px: a robot within about 1.7 m) is a piece wherever it lies


def drop_fragments(boxes: np.ndarray, scores: np.ndarray, panorama, max_aspect: float = FRAGMENT_ASPECT,
                   touch_px: float = FRAGMENT_TOUCH_PX,
                   tall_px: float = FRAGMENT_TALL_PX) -> tuple[np.ndarray, np.ndarray]:
    """Boxes on a piece of a robot, dropped: (boxes [K, 4], scores [K]) in panorama px.

    A robot's box is about as wide as it is tall (the simulator's robots: width / height
    0.85-1.2 for 91% of the boxes).  The detector also puts weak boxes (score 0.3-0.65) on
    1-4 px wide slivers at the side of a robot, or where the panorama's edge cuts it; the
    field angle of such a sliver puts the robot 5-20 m away, and those few boxes made most
    of the detector PLKF's error (cbc bench plkf: 2% of the samples over 0.3 m, 68% of the
    summed error).  A box narrower than `max_aspect` times its height is dropped when it
    lies within `touch_px` of a wider box it overlaps vertically by half its height (wrap
    copies included), touches the panorama's left or right edge, or is at least `tall_px`
    tall.  A short narrow box alone (a far robot, 2-4 px wide beyond 3.5 m, where a pixel of
    rasterisation moves the aspect by 15-30%) is kept: its bearing is still a measurement.
    A tall one is not a whole robot: of 37885 boxes at least 12 px tall in 4 x 40 s of cbc
    bench plkf's episodes, the 0.1st percentile of width / height was 0.86 and the 6 under
    0.7 were robots within 1.2 m peeking 2-4 px wide out behind a nearer one, 2.1-2.3 px
    from its box (outside the touch distance), reading them 32-90% too narrow; one put the
    PLKF 10.7 m off, 50% of those episodes' summed squared error.
    `max_aspect` 0 keeps every box.  Why 0.7 (it was 0.5): in 2 x 20 s of cbc bench plkf's
    episodes, 270 boxes under 0.7 of their height lay beside a wider box, 125 of them at
    0.5-0.6; all but one were robots beyond 3 m peeking out behind a nearer robot (a whole
    robot's box is 0.85-1.2 as wide as it is tall, so a box under 0.7 shows at most 82% of
    its width and reads it at least 20% too far), and the one within 3 m (2.4 x 4.6 px on
    the edge of a robot 0.84 m away) put the PLKF 8.7 m off, 86% of the episodes' summed
    squared error.
    """
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    scores = np.asarray(scores, float).reshape(-1)
    width, height = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    narrow = width < max_aspect * height
    if not narrow.any():
        return boxes, scores
    shifts = wrap_shifts(panorama)
    keep = np.ones(len(boxes), bool)
    for b in np.nonzero(narrow)[0]:
        if height[b] >= tall_px or boxes[b, 0] <= touch_px or boxes[b, 2] >= panorama.width_px - touch_px:
            keep[b] = False
            continue
        for a in np.nonzero(~narrow)[0]:
            overlap_y = min(boxes[a, 3], boxes[b, 3]) - max(boxes[a, 1], boxes[b, 1])
            if x_overlap_px(boxes[a], boxes[b], shifts) >= -touch_px and overlap_y >= 0.5 * height[b]:
                keep[b] = False
                break
    return boxes[keep], scores[keep]


PARTLY_HIDDEN_GAP = 0.5     # a box this many of its half-widths or closer to a wider one may be cut by it
# A box whose two sides lie in frames captured further apart than this takes its field angle from
# its height (HeightCue).  Measured against a sweep of the seams' capture gap (HeightCue's
# docstring): across a seam the width's error is the smaller up to about 3 ms, the height's from 4.
WIDTH_MAX_CAPTURE_GAP_S = 0.004
SEAM_MARGIN_PX = 2.0        # a box side this close to such a seam ends at it (boxes are good to about 1 px)
CLIP_MARGIN_PX = 1.0        # a box top or bottom this close to the first or last row a camera sees is cut by it


@dataclass
class HeightCue:
    """What a box's height tells of its robot's range: the field angle of a box that a nearer
    robot may cut, or that lies across two frames captured apart, from its height instead of
    its width; and of every other box, the mean of both, the height weighted `height_weight`.

    A robot partly behind a nearer one shows a narrower box, and its field angle, the PLKF's
    range, reads it too far: on flocking bags (seeds 4-6, 2026-12-21) those 0.25% of the
    samples had a mean error of 0.57 m and carried half of the squared position error.  The
    nearer robot hides columns of it, not rows, so the box's height still holds its range: the
    panorama's rows are linear in tan(elevation), and with the camera between the robots'
    bottom and top both box edges are the rim nearest to it, at horizontal distance d - l/2,
    so d = H / (tan_top - tan_bottom) + l/2 for robots of height H and diameter l.  The box
    height of the detector runs `offset_px` above the geometric one (the model's metadata
    `height_offset_px`; cbc detector calibrate fits it).  A box is taken as cut when it ends
    within `gap_half_widths` of its own half-width of a wider box's angular extent.  Replayed
    on those bags with the configuration's PLKF, the converged error went from 0.0195 +- 0.0401
    m to 0.0192 +- 0.0303 m with no offset and 0.0182 +- 0.0249 m with 1.14 px, 2.3% of the boxes
    taken as cut.  height_cue_measurements applies it, and moves the cut box's azimuth too.

    The same cue serves a box across the seam of two frames captured at different times
    (free-running cameras): each side is drawn where the robot was when its camera saw it, so
    the width gains the robot's azimuth change between the two captures (at 3 rad/s and 25 ms,
    75 mrad, about the field angle of a robot 4 m away), and the height does not.  On a
    two_groups episode (seed 0, 8 s, cameras 25 / 16.7 / 8.3 / 0 ms old) the seam boxes' field
    angle error was 13.9 mrad (std) by the width and 8.3 by the height, 22.1 and 7.6 at the 25-ms
    seam; inside one frame 6.4 and 7.9 (the width is kept there).  With each of the four seams'
    frames g apart (seeds 1-2, 8 s, 909-918 boxes across a seam), the field angle's rms error
    across a seam was 4.8 / 5.6 mrad by width / by height at g = 0, 5.2 / 5.7 at 2 ms, 6.5 / 5.9
    at 4 ms and 9.9 / 6.3 at 8.3 ms: the 4-ms threshold sits near where they cross.  Boxes
    ending at a seam of frames captured together were tried as cut there too (seeds 0-2, 8 s,
    78-97 boxes each): rms 10.2 / 4.3 / 6.1 mrad by width, 10.4 / 5.0 / 4.1 as cut, no
    consistent gain, so their width is kept.

    A whole box's height and width are two measurements of one range whose errors are only
    loosely related (both are 1-px box edges): on 300 nominal-look calibration scenes (cbc
    detector calibrate's, 1086 boxes of whole robots, their height not cut) the field angle's
    rms error was 5.21 mrad by the width, 5.41 by the height (correlation +0.18; 0.0-0.4 in bands
    of box height) and 4.07 by their mean with the height weighted 0.476 (fit_height_weight;
    0.39-0.69 in each band of box height from 4 to 48 px).  The model's metadata `height_weight` holds the weight
    cbc detector calibrate fits; 0 keeps every whole box's width.

    Wherever the box's top or bottom lies within `clip_margin_px` of the first or last row a
    camera sees in its columns (seen_rows_px, stitch.seen_rows; None: the panorama's height), a
    robot nearer than about 0.6 m on the cpu rig, its height is cut and its width is used,
    whatever else holds: on those scenes the 110 such boxes (9%) read 49 mrad (rms) off by the
    width and 180 by the height.

    partly_hidden: whether boxes beside a wider one are taken as cut; width_max_capture_gap_s:
    how far apart a box's sides may be captured for its width to count (a large value keeps
    every width)."""
    robot_height_m: float
    diameter_m: float
    camera_height_m: float
    offset_px: float = 0.0
    gap_half_widths: float = PARTLY_HIDDEN_GAP
    partly_hidden: bool = True
    width_max_capture_gap_s: float = WIDTH_MAX_CAPTURE_GAP_S
    seam_margin_px: float = SEAM_MARGIN_PX
    height_weight: float = 0.0
    seen_rows_px: tuple | None = field(default=None, repr=False)     # (first [W], end [W]) rows per column
    clip_margin_px: float = CLIP_MARGIN_PX

    def usable(self) -> bool:
        """The geometry above holds: the camera lies between the robots' bottom and top."""
        return 0.0 < self.camera_height_m < self.robot_height_m

    def geometric_height_px(self, distance_m: np.ndarray, panorama) -> np.ndarray:
        """[K] px: the height of a robot's box at horizontal distance distance_m, offset left out."""
        return panorama.focal_px * self.robot_height_m / (np.asarray(distance_m, float) - self.diameter_m / 2)

    def field_angles(self, boxes: np.ndarray, panorama) -> np.ndarray:
        """[K] rad: the field angle each box's height implies (geometric_height_px inverted)."""
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        dtan = np.maximum(boxes[:, 3] - boxes[:, 1] - self.offset_px, 1.0) / panorama.focal_px
        return subtended_angle_rad(self.robot_height_m / dtan + self.diameter_m / 2, self.diameter_m)

    def height_cut(self, boxes: np.ndarray, panorama) -> np.ndarray:
        """[K] bool: boxes whose top or bottom lies within clip_margin_px of the first or last row
        a camera sees anywhere in their columns: their height shows only part of the robot."""
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        if self.seen_rows_px is None:
            first = np.zeros(panorama.width_px)
            end = np.full(panorama.width_px, float(panorama.height_px))
        else:
            first, end = (np.asarray(rows, float) for rows in self.seen_rows_px)
        cut = np.zeros(len(boxes), bool)
        for k, (u0, v0, u1, v1) in enumerate(boxes):
            lo = int(np.clip(np.floor(u0), 0, len(first) - 1))
            hi = int(np.clip(np.ceil(u1), lo + 1, len(first)))
            cut[k] = (v0 <= first[lo:hi].max() + self.clip_margin_px) or (v1 >= end[lo:hi].min() - self.clip_margin_px)
        return cut


def cutting_sides(bearings: np.ndarray, angles: np.ndarray,
                  gap_half_widths: float = PARTLY_HIDDEN_GAP) -> tuple[np.ndarray, np.ndarray]:
    """([K] bool, [K] bool): boxes with a wider box's angular extent within gap_half_widths of
    their own half-width (HeightCue) on their counter-clockwise side (larger azimuth), and on
    their clockwise side: robots a nearer one may partly hide, and on which side."""
    bearings, angles = np.asarray(bearings, float).reshape(-1, 3), np.asarray(angles, float).reshape(-1)
    azimuth = np.arctan2(bearings[:, 1], bearings[:, 0])
    towards = np.angle(np.exp(1j * (azimuth[None, :] - azimuth[:, None])))     # [k, m]: m's azimuth from k's
    gap = np.abs(towards) - (angles[:, None] + angles[None, :]) / 2
    beside_wider = (angles[None, :] > angles[:, None]) & (gap < gap_half_widths * angles[:, None] / 2)
    return (beside_wider & (towards > 0)).any(axis=1), (beside_wider & (towards <= 0)).any(axis=1)


TORN_MAX_RATE_RAD_S = 4.0       # how fast a neighbour's azimuth turns at most (yaw rate, disturbance included)


def drop_torn_slivers(boxes: np.ndarray, scores: np.ndarray, panorama, captures: CameraCaptures, min_gap_s: float,
                      margin_px: float = SEAM_MARGIN_PX, max_aspect: float = FRAGMENT_ASPECT,
                      max_rate_rad_s: float = TORN_MAX_RATE_RAD_S) -> tuple[np.ndarray, np.ndarray]:
    """(boxes [K', 4], scores [K']) px without the second view of a robot that moved across the
    seam of two frames captured apart.

    Free-running cameras draw a robot on the seam of two frames captured apart where it was when
    each camera saw it; as it moves across the seam between the captures (the observer turning),
    it shows whole on one side and again as a sliver on the other, or in two pieces, and the
    detector sometimes boxes both: in 8-s two_groups episodes (seeds 0 and 1, cameras 25 / 16.7 /
    8.3 / 0 ms old) 15 of 4,392 and 9 of 4,398 kept boxes were such a second box, one robot
    reaching the tracker twice.  A sliver (narrower than max_aspect of its height) reaching
    within margin_px of a seam of frames captured more than min_gap_s apart (CameraCaptures.
    seams_apart), with a wider box on the seam's other side (by their centres) within the
    robot's possible motion between the two captures (margin_px plus max_rate_rad_s times their
    gap) that overlaps it vertically by half its height, is that robot's second view and
    dropped, as drop_fragments drops a piece touching its robot's box (there within 2 px; across
    such a seam the views lie up to that motion apart).  That took 8
    of the 15 and 4 of the 9 away, and no other box; on seed 1 the field-angle error std of the
    boxes ending at a seam went from 13.9 to 5.7 mrad, of their azimuth from 8.5 to 4.7 (bench.
    measurement_figures' seam rows, every box scored).  Two whole-looking boxes on
    the two sides of a seam stay: beyond 3 m two robots side by side a few px apart look the same
    (joining every such pair whose inner sides both ended at the seam joined 3 pairs on seed 0,
    one of them two robots, 43 mrad off)."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    scores = np.asarray(scores, float).reshape(-1)
    seams_u, gaps_s = captures.seams_apart(min_gap_s)
    if len(boxes) < 2 or not len(seams_u):
        return boxes, scores
    width, height = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    centre = (boxes[:, 0] + boxes[:, 2]) / 2
    keep = np.ones(len(boxes), bool)
    for k in np.nonzero(width < max_aspect * height)[0]:
        overlap = np.minimum(boxes[:, 3], boxes[k, 3]) - np.maximum(boxes[:, 1], boxes[k, 1])
        wider_beside = (width >= max_aspect * height) & (overlap >= 0.5 * height[k])
        apart_px = np.maximum(boxes[k, 0] - boxes[:, 2], boxes[:, 0] - boxes[k, 2])
        for u, gap_s in zip(seams_u, gaps_s):
            if not boxes[k, 0] - margin_px <= u <= boxes[k, 2] + margin_px:
                continue                                    # the sliver does not reach the seam
            reach_px = margin_px + max_rate_rad_s * gap_s / panorama.rad_per_px
            other_side = np.sign(centre - u) == -np.sign(centre[k] - u)
            if (wider_beside & other_side & (apart_px <= reach_px)).any():
                keep[k] = False
    return boxes[keep], scores[keep]


def panorama_measurements(boxes: np.ndarray, scores: np.ndarray, panorama, fragment_aspect: float = FRAGMENT_ASPECT,
                          height_cue: HeightCue | None = None, captures: CameraCaptures | None = None):
    """Detector boxes of one panorama (px) -> (boxes, scores, unit bearings [K, 3], field
    angles [K] rad), one per robot view (wrap copies and pieces of robots dropped): what
    detector_node publishes and the PLKF takes.  height_cue: the boxes' heights are measured
    too (height_cue_measurements), boxes across two frames captured more than
    height_cue.width_max_capture_gap_s apart among them (captures: when the panorama's frames
    were captured; None: all at once), and the second view of a robot that moved across such a
    seam is dropped (drop_torn_slivers); None: every box by its width and centre."""
    boxes, scores = drop_duplicate_boxes(boxes, scores, panorama)
    boxes, scores = drop_fragments(boxes, scores, panorama, fragment_aspect)
    if height_cue is None or not height_cue.usable():
        return (boxes, scores) + box_measurements(boxes, panorama)
    seams = None
    if captures is not None:
        boxes, scores = drop_torn_slivers(boxes, scores, panorama, captures, height_cue.width_max_capture_gap_s,
                                          height_cue.seam_margin_px, fragment_aspect)
        across, left, right = (gap > height_cue.width_max_capture_gap_s
                               for gap in captures.box_gaps_s(boxes, height_cue.seam_margin_px))
        seams = (across, left & ~across, right & ~across)
    return (boxes, scores) + height_cue_measurements(boxes, panorama, height_cue, seams)


def height_cue_measurements(boxes: np.ndarray, panorama, height_cue: HeightCue,
                            seams: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(unit bearings [K, 3], field angles [K] rad) of one panorama's boxes (px), their heights
    measured too (HeightCue).  Boxes whose width does not hold their range take their field
    angle from their height: boxes a nearer robot may cut (cutting_sides, where
    height_cue.partly_hidden), and, with seams = (across [K], left [K], right [K]) bool, boxes
    across the seam of two frames captured at different times and boxes whose left or right
    side ends at such a seam.  Every other box takes the mean of its width's and its height's,
    the height weighted height_cue.height_weight.  A box whose height the cameras' view cuts
    (HeightCue.height_cut) keeps its width's.

    A cut box's centre's azimuth also moves by half the angle hidden, the height's field angle
    less the width's, towards the hiding robot or seam (where the box is cut on one side only).
    Why the azimuth: the box centre is the centre of the visible part, an error that lasts as
    long as the robots stay so and that no filter averages away.  On the flocking bags of seeds
    4-6 (2026-12-21) the 528 boxes taken as cut by a robot pointed 14.9 mrad rms off their robots'
    centres, and 5.7 mrad once moved (it grew, from 3.7 to 4.4 mrad, only on the 56 that ended 2
    px or more from the wider box); replayed with the configuration's PLKF, the converged error of
    the partly hidden samples went from 0.079 +- 0.046 m to 0.068 +- 0.050 m and their position
    NEES from 14.0 to 2.4.  A box across a seam keeps its centre: its sides moved apart or
    together by the same angle.  The elevation's near-rim correction (centre_elevation_tan)
    takes the height's field angle too (elevation error 2.0 -> 1.8 mrad rms on the cut boxes)."""
    bearings, width_angles = box_measurements(boxes, panorama)
    counter_clockwise = clockwise = across = np.zeros(len(width_angles), bool)
    if height_cue.partly_hidden and len(width_angles) >= 2:
        counter_clockwise, clockwise = cutting_sides(bearings, width_angles, height_cue.gap_half_widths)
    if seams is not None:
        across, left, right = (np.asarray(side, bool).reshape(-1) for side in seams)
        # the panorama's u grows clockwise: a box's left side is its counter-clockwise one
        counter_clockwise, clockwise = counter_clockwise | left, clockwise | right
    height_whole = ~height_cue.height_cut(boxes, panorama)
    counter_clockwise, clockwise, across = (side & height_whole for side in (counter_clockwise, clockwise, across))
    by_height = counter_clockwise | clockwise | across
    blended = height_whole & ~by_height & (height_cue.height_weight > 0)
    if not (by_height | blended).any():
        return bearings, width_angles
    height_angles = height_cue.field_angles(boxes, panorama)
    mean_angles = (1.0 - height_cue.height_weight) * width_angles + height_cue.height_weight * height_angles
    angles = np.where(by_height, height_angles, np.where(blended, mean_angles, width_angles))
    hidden_half_rad = np.maximum(angles - width_angles, 0.0) / 2
    one_side = ~across & (counter_clockwise ^ clockwise)
    shift_rad = np.where(one_side, np.where(counter_clockwise, hidden_half_rad, -hidden_half_rad), 0.0)
    return box_measurements(boxes, panorama, field_angles=angles, azimuth_shift_rad=shift_rad)[0], angles


def box_measurements(boxes: np.ndarray, panorama, scale_x: float = 1.0, scale_y: float = 1.0,
                     field_angles: np.ndarray | None = None, azimuth_shift_rad: np.ndarray | float = 0.0):
    """(unit bearings [K, 3], field angles [K] rad) of boxes given in detector-input pixels,
    with (scale_x, scale_y) = panorama pixels per input pixel.  field_angles: the boxes' field
    angles where known otherwise (height_cue_measurements), None: from their widths; they set the
    elevation's near-rim correction.  azimuth_shift_rad: added to each box centre's azimuth."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    u = (boxes[:, 0] + boxes[:, 2]) / 2 * scale_x
    v = (boxes[:, 1] + boxes[:, 3]) / 2 * scale_y
    angles = (panorama.angle_of_width((boxes[:, 2] - boxes[:, 0]) * scale_x) if field_angles is None
              else np.asarray(field_angles, float).reshape(-1))
    el = np.arctan(centre_elevation_tan(np.tan(panorama.elevation(v)), angles))
    return unit_direction(panorama.azimuth(u) + azimuth_shift_rad, el).reshape(-1, 3), angles


def centre_elevation_tan(box_centre_tan: np.ndarray, field_angle_rad: np.ndarray) -> np.ndarray:
    """tan(elevation) of a cylinder's centre from that of its box's vertical centre.

    The panorama's rows are linear in tan(elevation), so the box's vertical centre has the
    mean tan of its top and bottom edges.  With the camera between the cylinder's bottom and
    top (ground robots of one height, cameras on the body), both edges are the rim nearest to
    the camera, at horizontal distance d - l/2 rather than the centre's d: the box centre's
    tan is the centre's times d / (d - l/2).  With sin(theta / 2) = (l/2) / d from the field
    angle, the centre's tan is the box's times 1 - sin(theta / 2).  Uncorrected, the bearing
    pointed 31 mrad low at 0.5-1 m and 2 mrad low at 2-3 m (cpu profile), an error that is
    the same in every frame and that a filter cannot average away.  (A camera above the
    cylinder's top sees its far top rim instead; this correction does not hold there.)"""
    return np.asarray(box_centre_tan, float) * (1.0 - np.sin(np.clip(np.asarray(field_angle_rad, float), 0.0,
                                                                     np.pi) / 2))


def matched_widths(predictions: list, truths: list, iou_threshold: float = 0.5,
                   truth_widths: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(predicted widths [M], true widths [M]) px of every predicted box whose best-IoU true box
    overlaps it by at least `iou_threshold`: predictions [(boxes, scores)], truths [boxes].
    The true width is the true box's, or its entry of `truth_widths` [widths per scene] when
    given (NaN entries: left out)."""
    boxes, true_w = matched_boxes(predictions, truths, iou_threshold, truth_widths)
    return boxes[:, 2] - boxes[:, 0], true_w


def matched_boxes(predictions: list, truths: list, iou_threshold: float = 0.5,
                  truth_widths: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(predicted boxes [M, 4], true widths [M] px) of matched_widths' matches."""
    pred, true_w = [], []
    for k, ((boxes, _), gt) in enumerate(zip(predictions, truths)):
        if not len(boxes) or not len(gt):
            continue
        iou = box_iou(boxes, gt)
        best = iou.argmax(1)
        hit = iou[np.arange(len(boxes)), best] >= iou_threshold
        widths = gt[:, 2] - gt[:, 0] if truth_widths is None else np.asarray(truth_widths[k], float)
        hit &= np.isfinite(widths[best])
        pred.append(np.asarray(boxes, float)[hit])
        true_w.append(widths[best[hit]])
    return (np.concatenate(pred) if pred else np.zeros((0, 4))), (np.concatenate(true_w) if true_w else np.zeros(0))


def fit_height_offset(boxes: np.ndarray, whole_widths_px: np.ndarray, panorama, cue: HeightCue) -> float:
    """The median px by which box heights exceed the geometric height of their robots (cue's
    geometry, its offset left out), from matched boxes [M, 4] and their robots' whole widths [M]
    px (their distances), boxes whose height the cameras' view cuts (HeightCue.height_cut) left
    out; 0 with none."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    whole = ~cue.height_cut(boxes, panorama)
    if not whole.any():
        return 0.0
    distance_m = subtended_distance_m(panorama.angle_of_width(np.asarray(whole_widths_px, float)[whole]), cue.diameter_m)
    heights_px = boxes[whole, 3] - boxes[whole, 1]
    return float(np.median(heights_px - cue.geometric_height_px(distance_m, panorama)))


def fit_height_weight(boxes: np.ndarray, whole_widths_px: np.ndarray, panorama, cue: HeightCue) -> tuple[float, dict]:
    """(weight, figures): the weight on the height's field angle (HeightCue.height_weight, in [0,
    1]) whose mean with the width's has the least mean squared error against the field angle of
    the robots' whole widths [M] px, over matched boxes [M, 4] px (widths calibrated) whose
    height the cameras' view does not cut, cue's offset taken out; and the rms errors (mrad) by
    the width, by the height and by that mean, with the number of boxes.  Weight 0 with fewer
    than 2 boxes."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    whole = ~cue.height_cut(boxes, panorama)
    boxes = boxes[whole]
    true_rad = panorama.angle_of_width(np.asarray(whole_widths_px, float)[whole])
    by_width = panorama.angle_of_width(boxes[:, 2] - boxes[:, 0]) - true_rad
    by_height = cue.field_angles(boxes, panorama) - true_rad
    apart = by_width - by_height
    weight = 0.0
    if len(boxes) >= 2 and np.mean(apart ** 2) > 0:
        weight = float(np.clip(np.mean(by_width * apart) / np.mean(apart ** 2), 0.0, 1.0))
    rms_mrad = lambda e: float(1e3 * np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")
    return weight, {"boxes": int(len(boxes)), "height_cut_boxes": int((~whole).sum()),
                    "rms_by_width_mrad": rms_mrad(by_width), "rms_by_height_mrad": rms_mrad(by_height),
                    "rms_by_mean_mrad": rms_mrad(by_width - weight * apart)}


def fit_width_calibration(pred_w_px: np.ndarray, true_w_px: np.ndarray, bins: int = 8,
                          min_per_bin: int = 20) -> list:
    """[[predicted width px, true / predicted ratio], ...] knots, sorted by width: the median ratio
    in each of up to `bins` equal-count bins of predicted width (fewer when there are fewer than
    `min_per_bin` boxes per bin; [] = no calibration when there are fewer than that in all)."""
    pred_w_px, true_w_px = np.asarray(pred_w_px, float), np.asarray(true_w_px, float)
    ok = (pred_w_px > 0) & (true_w_px > 0)
    pred_w_px, true_w_px = pred_w_px[ok], true_w_px[ok]
    bins = min(bins, len(pred_w_px) // min_per_bin)
    if bins < 1:
        return []
    order = np.argsort(pred_w_px)
    knots = []
    for part in np.array_split(order, bins):
        knots.append([float(np.median(pred_w_px[part])), float(np.median(true_w_px[part] / pred_w_px[part]))])
    return knots


def calibrated_widths(width_px: np.ndarray, knots: list) -> np.ndarray:
    """Widths corrected by the knots' ratio, interpolated in log width (the end ratios beyond)."""
    width_px = np.asarray(width_px, float)
    if not knots:
        return width_px
    k = np.asarray(knots, float)
    ratio = np.interp(np.log(np.maximum(width_px, 1e-6)), np.log(k[:, 0]), k[:, 1])
    return width_px * ratio


def calibrate_box_widths(boxes: np.ndarray, knots: list) -> np.ndarray:
    """Boxes [K, 4] with their widths corrected (centre and height kept)."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    if not knots or not len(boxes):
        return boxes
    cx = (boxes[:, 0] + boxes[:, 2]) / 2
    half = calibrated_widths(boxes[:, 2] - boxes[:, 0], knots) / 2
    return np.stack([cx - half, boxes[:, 1], cx + half, boxes[:, 3]], -1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix [len(a), len(b)] of (u0, v0, u1, v1) boxes."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=-1)
    area = lambda x: np.prod(np.clip(x[:, 2:] - x[:, :2], 0, None), axis=-1)
    return inter / np.maximum(area(a)[:, None] + area(b)[None, :] - inter, 1e-9)


def average_precision(predictions: list, truths: list, iou_threshold: float = 0.5) -> float:
    """VOC-style AP (all-point interpolation): predictions [(boxes, scores)], truths [boxes]."""
    records, n_true = [], sum(len(t) for t in truths)
    for (boxes, scores), gt in zip(predictions, truths):
        used = np.zeros(len(gt), bool)
        iou = box_iou(boxes, gt) if len(gt) and len(boxes) else np.zeros((len(boxes), len(gt)))
        for k in np.argsort(-scores):
            j = int(np.argmax(iou[k])) if len(gt) else -1
            hit = j >= 0 and iou[k, j] >= iou_threshold and not used[j]
            if hit:
                used[j] = True
            records.append((scores[k], hit))
    if n_true == 0:
        return float("nan")
    records.sort(key=lambda r: -r[0])
    hits = np.array([h for _, h in records], float)
    tp, fp = np.cumsum(hits), np.cumsum(1 - hits)
    recall = tp / n_true
    precision = tp / np.maximum(tp + fp, 1e-9)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    return float(np.sum((mrec[1:] - mrec[:-1]) * mpre[1:]))
