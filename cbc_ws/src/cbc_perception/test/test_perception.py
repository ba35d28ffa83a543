"""cbc_perception core: stitching geometry, ONNX parity, detection bearings, attention labels,
and the errors for bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cbc_perception.attention import AttentionConfig, OnnxAttention, build_unet, export_attention
from cbc_perception.detector import DetectorConfig, build_net
from cbc_perception.detector_cli import OnnxDetector, export, to_input
from cbc_perception.labels import gaussian_heatmap, make_labels, project_neighbours
from cbc_perception.stitch import Stitcher
from cbc_sim.bag import BagWriter
from cbc_sim.camera import load_rig
from cbc_sim.errors import InputError
from cbc_sim.kinematics import wrap_angle
from cbc_sim.params import RobotParams
from cbc_sim.render import Renderer, RenderOptions
from cbc_sim.ros_convert import odometry_msg

REPO = Path(__file__).resolve().parents[4]


def spot_frames(rig, direction_body: np.ndarray) -> list:
    """Black frames with a 3x3 white spot wherever each camera sees the given direction."""
    frames = []
    for cam in rig.cameras:
        img = np.zeros((cam.height_px, cam.width_px, 3), np.uint8)
        u, v, depth = cam.project(cam.mount_xyz_m + direction_body[None])
        if depth[0] > 0 and 1 <= u[0] < cam.width_px - 1 and 1 <= v[0] < cam.height_px - 1:
            img[int(v[0]) - 1:int(v[0]) + 2, int(u[0]) - 1:int(u[0]) + 2] = 255
        frames.append(img)
    return frames


@pytest.mark.parametrize("profile", ["cpu", "paper"])
def test_a_known_ray_lands_on_its_panorama_column_across_every_seam(profile):
    rig = load_rig(None, profile)
    stitcher = Stitcher(rig)
    pano = rig.panorama
    seams = [np.arctan2(np.sin(c.yaw_rad + d), np.cos(c.yaw_rad + d)) for c in rig.cameras for d in (np.pi / 4,)]
    azimuths = [a + e for a in seams for e in (-0.03, -0.01, 0.01, 0.03)] + [c.yaw_rad for c in rig.cameras]
    for az in azimuths:
        direction = np.array([np.cos(az), np.sin(az), -0.05])
        panorama, _ = stitcher.stitch(spot_frames(rig, direction))
        cols = np.nonzero(panorama.max(axis=(0, 2)) > 60)[0]
        assert len(cols), f"azimuth {np.degrees(az):.1f} deg: the spot is lost in the panorama"
        # the spot shows in the core and maybe again in a wrap column: compare azimuths modulo 2 pi
        diff = np.angle(np.exp(1j * (pano.azimuth(cols + 0.5) - az)))
        err_px = np.abs(diff).min() / pano.rad_per_px
        assert err_px <= 2.0, f"azimuth {np.degrees(az):.1f} deg: spot at columns {cols}, {err_px:.1f} px off"


def test_stitcher_refuses_frames_of_the_wrong_size_naming_the_camera():
    rig = load_rig(None, "cpu")
    cam = rig.cameras[0]
    frames = [np.zeros((cam.height_px, cam.width_px, 3), np.uint8) for _ in rig.cameras]
    frames[2] = np.zeros((cam.height_px + 1, cam.width_px, 3), np.uint8)
    with pytest.raises(InputError, match=rf"camera_2, field 'size': expected {cam.width_px}x{cam.height_px} rgb8"):
        Stitcher(rig).stitch(frames)


def test_detector_and_attention_onnx_agree_with_torch(tmp_path):
    import torch
    torch.manual_seed(0)
    config = DetectorConfig.profile("cpu")
    net = build_net(config).eval()
    torch.save({"config": config.to_dict(), "state_dict": net.state_dict(), "profile": "cpu"}, tmp_path / "detector.pt")
    det = OnnxDetector(export(tmp_path))
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, config.input_height, config.input_width)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    assert np.allclose(det.model(x), ref, atol=1e-3 * max(1.0, np.abs(ref).max()))

    acfg = AttentionConfig.profile("cpu")
    unet = build_unet(acfg).eval()
    (tmp_path / "att").mkdir()
    torch.save({"config": acfg.to_dict(), "state_dict": unet.state_dict(), "profile": "cpu", "labels": "truth"},
               tmp_path / "att" / "attention.pt")
    att = OnnxAttention(export_attention(tmp_path / "att"))
    xa = np.random.default_rng(1).uniform(0, 255, (1, 3, acfg.input_height, acfg.input_width)).astype(np.float32)
    with torch.no_grad():
        ref = unet(torch.from_numpy(xa)).numpy()
    assert np.allclose(att.model(xa), ref, atol=1e-3 * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("rel_xy", [(1.5, 0.4), (-1.0, -1.2), (0.3, 1.8), (-2.2, 0.05)])
def test_a_rendered_robot_is_detected_within_two_degrees_of_its_bearing(rel_xy):
    rig = load_rig(None, "cpu")
    robot = RobotParams()
    renderer = Renderer(rig, robot, 0, RenderOptions(randomize=False, noise_std=2.0))
    images, _, _ = renderer.render(np.zeros(2), 0.0, np.array([rel_xy]))
    panorama, _ = Stitcher(rig).stitch(list(images))
    det = OnnxDetector(REPO / "models" / "detector_cpu.onnx")
    boxes, scores = det.detect(panorama)
    assert len(boxes) >= 1, "the committed detector missed a lone robot"
    from cbc_perception.detector import box_measurements
    bearings, angles = box_measurements(boxes[:1], rig.panorama)
    truth = np.array([rel_xy[0], rel_xy[1], robot.height_m / 2 - rig.camera_height_m])
    truth /= np.linalg.norm(truth)
    err_deg = np.degrees(np.arccos(np.clip(bearings[0] @ truth, -1, 1)))
    assert err_deg < 2.0, f"bearing off by {err_deg:.2f} deg"
    expected_angle = robot.diameter_m / np.linalg.norm(rel_xy)
    assert 0.5 * expected_angle < angles[0] < 1.6 * expected_angle


@pytest.mark.parametrize("distance_m", [0.6, 1.2, 2.5])
def test_the_true_box_of_a_rendered_robot_points_at_its_centre(distance_m):
    """Renderer, stitcher and box_measurements agree on the geometry: the box of a robot's
    pixels in the stitched id buffer gives the bearing of the robot's centre without bias,
    near or far (the elevation from the box's near-rim edges corrected; before, 31 mrad low
    at 0.6-1 m), over 24 azimuths."""
    from cbc_perception.detector import box_measurements
    from cbc_perception.scenes import boxes_from_ids
    rig = load_rig(None, "cpu")
    robot = RobotParams()
    renderer, stitcher = Renderer(rig, robot, 0, RenderOptions(randomize=False)), Stitcher(rig)
    az_err, el_err = [], []
    for az in np.linspace(-np.pi, np.pi, 24, endpoint=False) + 0.05:
        rel = distance_m * np.array([np.cos(az), np.sin(az)])
        _, ids, _ = renderer.render(np.zeros(2), 0.0, rel[None])
        boxes, _ = boxes_from_ids(stitcher.stitch_ids(ids))
        boxes = boxes[np.argsort(boxes[:, 2] - boxes[:, 0])[-1:]]          # a seam's wrap copy: the whole one
        g = box_measurements(boxes, rig.panorama)[0][0]
        centre_tan = (robot.height_m / 2 - rig.camera_height_m) / distance_m
        az_err.append(wrap_angle(np.arctan2(g[1], g[0]) - az))
        el_err.append(np.arcsin(g[2]) - np.arctan(centre_tan))
    assert abs(np.mean(az_err)) < 2e-3 and abs(np.mean(el_err)) < 2e-3, (np.mean(az_err), np.mean(el_err))


@pytest.mark.parametrize("azimuth_rad", [np.pi, np.pi - 0.25, -np.pi + 0.2])
def test_a_robot_on_the_panorama_seam_is_measured_once(azimuth_rad):
    """The wrap margin shows a robot near the seam twice (one copy often cut by the edge):
    the detector node's conversion keeps one box, with the right bearing and size."""
    from cbc_perception.detector import panorama_measurements
    rig = load_rig(None, "cpu")
    robot = RobotParams()
    rel_xy = 1.2 * np.array([np.cos(azimuth_rad), np.sin(azimuth_rad)])
    images, _, _ = Renderer(rig, robot, 0, RenderOptions(randomize=False, noise_std=2.0)).render(
        np.zeros(2), 0.0, rel_xy[None])
    panorama, _ = Stitcher(rig).stitch(list(images))
    raw_boxes, raw_scores = OnnxDetector(REPO / "models" / "detector_cpu.onnx").detect(panorama)
    assert len(raw_boxes) == 2, "expected the robot's two wrap copies from the raw detector"
    boxes, _, bearings, angles = panorama_measurements(raw_boxes, raw_scores, rig.panorama)
    assert len(boxes) == 1
    truth = np.r_[rel_xy, robot.height_m / 2 - rig.camera_height_m]
    err_deg = np.degrees(np.arccos(np.clip(bearings[0] @ truth / np.linalg.norm(truth), -1, 1)))
    assert err_deg < 2.0
    expected_angle = robot.diameter_m / 1.2
    assert 0.7 * expected_angle < angles[0] < 1.4 * expected_angle


def test_a_robot_partly_behind_a_nearer_one_is_ranged_by_its_box_height():
    """A robot at 2.5 m, a third of it behind one at 0.8 m: its box is narrower, so its width reads
    it too far; its height, which the nearer robot does not cut, reads it closer to the truth,
    and its azimuth, moved towards the nearer robot, too."""
    from cbc_perception.detector import panorama_measurements
    rig = load_rig(None, "cpu")
    robot = RobotParams()
    near, far = np.array([0.8, 0.0]), 2.5 * np.array([np.cos(np.radians(14.0)), np.sin(np.radians(14.0))])
    images, _, _ = Renderer(rig, robot, 0, RenderOptions(randomize=False, noise_std=2.0)).render(
        np.zeros(2), 0.0, np.stack([near, far]))
    panorama, _ = Stitcher(rig).stitch(list(images))
    detector = OnnxDetector(REPO / "models" / "detector_cpu.onnx")
    raw = detector.detect(panorama)
    cue = detector.height_cue(rig, robot.height_m, robot.diameter_m)
    boxes, _, bearings, by_width = panorama_measurements(*raw, rig.panorama)
    _, _, moved, with_cue = panorama_measurements(*raw, rig.panorama, height_cue=cue)
    assert len(by_width) == 2
    far_k = int(np.argmax(np.arctan2(bearings[:, 1], bearings[:, 0])))
    to_range = lambda angle: robot.diameter_m / 2 / np.sin(angle / 2)
    width_error = to_range(by_width[far_k]) - 2.5
    assert width_error > 0.25                          # the cut box: 10% too far or more
    assert abs(to_range(with_cue[far_k]) - 2.5) < width_error / 2
    # the nearer, whole one takes the model's mean of its width's and height's field angles
    near_k = 1 - far_k
    by_height = cue.field_angles(boxes[near_k], rig.panorama)[0]
    assert with_cue[near_k] == pytest.approx((1 - cue.height_weight) * by_width[near_k] + cue.height_weight * by_height)
    assert abs(to_range(with_cue[near_k]) - 0.8) < 0.03
    # the cut box's centre is its visible part's, off towards the open side; moved by half the
    # hidden angle, it points closer to the robot's centre (measured: 10.2 -> 4.4 mrad)
    azimuth_error = lambda g: wrap_angle(np.arctan2(g[1], g[0]) - np.radians(14.0))
    assert azimuth_error(bearings[far_k]) > 5e-3
    assert abs(azimuth_error(moved[far_k])) < 0.6 * azimuth_error(bearings[far_k])
    azimuth = lambda g: np.arctan2(g[1], g[0])
    assert azimuth(moved[near_k]) == pytest.approx(azimuth(bearings[near_k]), abs=1e-12)   # its centre stays


@pytest.mark.parametrize("yaw_rate_rps, offset_deg", [(2.5, 1.0), (-2.5, 1.0), (-2.5, -1.0)])
def test_a_robot_on_the_seam_of_frames_of_different_times_is_ranged_by_its_height(yaw_rate_rps, offset_deg):
    """Free-running cameras, camera 0's frame 25 ms older than camera 3's, the observer turning:
    a robot 2 m away on their seam is drawn in two pieces of different times, so its box is too
    wide or too narrow (or shows one piece only, ending at the seam).  With the frames' capture
    times its range comes from its height, within 8% of the truth (measured: 0.5-3.7%), where
    the width misses by 12% or more (measured 13-85%); a piece's centre moves towards where the
    robot was when that camera saw it (measured: 30.1 -> 1.8 mrad off)."""
    from cbc_perception.detector import panorama_measurements
    from cbc_perception.stitch import CameraCaptures
    rig = load_rig(None, "cpu")
    robot = RobotParams()
    axes = np.stack([c.axes()[2] for c in rig.cameras])
    yaw = np.arctan2(axes[:, 1], axes[:, 0])
    seam_rad = yaw[0] + wrap_angle(yaw[3] - yaw[0]) / 2 + np.radians(offset_deg)
    delays_s = np.array([0.025, 0.01667, 0.00833, 0.0])
    neighbour = 2.0 * np.array([np.cos(seam_rad), np.sin(seam_rad)])
    # the observer at the origin turns; camera k saw it delays_s[k] before the panorama's stamp (0)
    poses = [(np.stack([np.zeros(2), neighbour]), np.array([-yaw_rate_rps * d, 0.0])) for d in delays_s]
    frames, _ = Renderer(rig, robot, 0, RenderOptions(randomize=False, noise_std=2.0)).render_swarm_per_camera(poses)
    panorama, _ = Stitcher(rig).stitch(list(frames[0]))
    detector = OnnxDetector(REPO / "models" / "detector_cpu.onnx")
    raw = detector.detect(panorama)
    cue = detector.height_cue(rig, robot.height_m, robot.diameter_m, height_weight=0.0)   # the widths as they are
    captures = CameraCaptures(rig, -np.round(delays_s * 1e9).astype(np.int64))
    boxes, _, by_width_bearings, by_width = panorama_measurements(*raw, rig.panorama, height_cue=cue)
    same, _, bearings, angles = panorama_measurements(*raw, rig.panorama, height_cue=cue, captures=captures)
    assert len(boxes) == len(same) == 1 and np.array_equal(boxes, same)
    to_range = lambda angle: robot.diameter_m / 2 / np.sin(angle / 2)
    width_error = abs(to_range(by_width[0]) - 2.0)
    assert width_error > 0.24
    assert abs(to_range(angles[0]) - 2.0) < 0.16
    # where the robot was, seen from the observer, when the box was captured
    age_s = -1e-9 * captures.box_stamps_ns(boxes)[0]
    azimuth = lambda g: np.arctan2(g[1], g[0])
    azimuth_error = lambda g: wrap_angle(azimuth(g) - (seam_rad + yaw_rate_rps * age_s))
    across, left, right = captures.box_gaps_s(boxes)
    if across[0] > 0:           # the two pieces' sides: the centre stays (its elevation takes the new range)
        assert azimuth(bearings[0]) == pytest.approx(azimuth(by_width_bearings[0]), abs=1e-9)
    else:                       # one piece ending at the seam: its centre moves towards the hidden rest
        assert left[0] > 0 or right[0] > 0
        assert abs(azimuth_error(bearings[0])) < 0.5 * abs(azimuth_error(by_width_bearings[0]))
    # cameras triggered together: every width counts
    triggered = CameraCaptures(rig, np.zeros(4, np.int64))
    assert np.array_equal(panorama_measurements(*raw, rig.panorama, height_cue=cue, captures=triggered)[3], by_width)


def test_a_cut_box_is_measured_from_its_height_and_its_hidden_side():
    """Hand-made boxes: a narrow box touching a wide one is ranged by its height, and its centre
    moves by half the hidden angle towards the wide box; a box between two wide ones keeps its
    centre; a lone box is measured by its width and centre alone."""
    from cbc_perception.detector import HeightCue, box_measurements, centre_elevation_tan, height_cue_measurements
    pano = load_rig(None, "cpu").panorama
    cue = HeightCue(0.25, 0.3, 0.2, offset_px=1.0)
    height_px = pano.focal_px * 0.25 / (2.0 - 0.15) + 1.0        # a robot 2 m away ...
    wide = [200.0, 30.0, 240.0, 70.0]
    cut = [240.0, 40.0, 245.0, 40.0 + height_px]                  # ... showing 5 px, right of the wide box
    bearings, angles = height_cue_measurements(np.array([wide, cut]), pano, cue)
    true_angle = 2 * np.arcsin(0.15 / 2.0)
    assert angles[1] == pytest.approx(true_angle) and angles[0] == pytest.approx(pano.angle_of_width(40.0))
    centre_az = pano.azimuth(242.5)
    hidden_rad = true_angle - pano.angle_of_width(5.0)
    # the wide box lies left, at larger azimuth (counter-clockwise): the robot's centre too
    assert np.arctan2(bearings[1, 1], bearings[1, 0]) == pytest.approx(centre_az + hidden_rad / 2)
    box_tan = np.tan(pano.elevation(40.0 + height_px / 2))
    assert np.arcsin(bearings[1, 2]) == pytest.approx(np.arctan(centre_elevation_tan(box_tan, true_angle)))
    by_width = box_measurements(np.array([wide, cut]), pano)
    assert np.allclose(bearings[0], by_width[0][0])               # the wide one is not cut
    # the same box between two wide ones: which side hides it is unknown, the centre stays
    between, _ = height_cue_measurements(np.array([wide, cut, [245.0, 30.0, 285.0, 70.0]]), pano, cue)
    assert np.arctan2(between[1, 1], between[1, 0]) == pytest.approx(centre_az)
    alone = height_cue_measurements(np.array([cut]), pano, cue)
    assert np.allclose(alone[0], box_measurements(np.array([cut]), pano)[0])


def test_a_whole_box_takes_the_weighted_mean_of_its_width_and_height_unless_its_height_is_cut():
    """Hand-made boxes: a lone box takes (1 - w) times its width's field angle plus w times its
    height's; one whose bottom reaches the last row the cameras see in its columns keeps its
    width's; weight 0 keeps every width."""
    from cbc_perception.detector import HeightCue, box_measurements, height_cue_measurements
    from cbc_perception.stitch import seen_rows
    rig = load_rig(None, "cpu")
    pano = rig.panorama
    first, end = seen_rows(rig)
    seam_u = int(np.argmin(end))                                   # a column on a seam sees the fewest rows
    cue = HeightCue(0.25, 0.3, 0.2, offset_px=1.0, height_weight=0.4, seen_rows_px=(first, end))
    whole = [300.0, 40.0, 310.0, 52.0]
    low = [seam_u - 20.0, 50.0, seam_u + 20.0, float(end[seam_u]) - 0.5]   # a near robot, its bottom out of view
    boxes = np.array([whole, low])
    assert cue.height_cut(boxes, pano).tolist() == [False, True]
    bearings, angles = height_cue_measurements(boxes, pano, cue)
    width_angles = box_measurements(boxes, pano)[1]
    assert angles[0] == pytest.approx(0.6 * width_angles[0] + 0.4 * cue.field_angles(boxes[:1], pano)[0])
    assert angles[1] == width_angles[1]
    assert np.allclose(bearings, box_measurements(boxes, pano, field_angles=angles)[0])   # the centres stay
    cue.height_weight = 0.0
    assert np.array_equal(height_cue_measurements(boxes, pano, cue)[1], width_angles)
    # without the cameras' view the panorama's own rows bound the boxes
    assert HeightCue(0.25, 0.3, 0.2).height_cut(np.array([[10.0, 0.5, 20.0, 30.0], [10.0, 5.0, 20.0, 30.0]]),
                                                pano).tolist() == [True, False]


def test_seen_rows_are_where_the_stitched_panorama_shows_camera_pixels():
    from cbc_perception.stitch import seen_rows
    rig = load_rig(None, "cpu")
    cam = rig.cameras[0]
    white = [np.full((cam.height_px, cam.width_px, 3), 255, np.uint8)] * len(rig.cameras)
    lit = Stitcher(rig).stitch(white)[0].max(axis=2) > 0
    first, end = seen_rows(rig)
    rows = np.arange(rig.panorama.height_px)[:, None]
    assert np.array_equal(lit, (rows >= first) & (rows < end))
    assert first.min() == 0 and end.max() == rig.panorama.height_px       # on a camera's axis: every row
    assert 10 <= first.max() <= 16 and 80 <= end.min() <= 86               # on a seam (90-degree frames): fewer


def test_seam_columns_lie_halfway_between_the_cameras_axes():
    from cbc_perception.stitch import CameraCaptures, seam_columns
    rig = load_rig(None, "cpu")
    u, left, right = seam_columns(rig)
    assert np.degrees(rig.panorama.azimuth(u)) == pytest.approx([135.0, 45.0, -45.0, -135.0])
    assert list(zip(left.tolist(), right.tolist())) == [(2, 1), (1, 0), (0, 3), (3, 2)]
    captures = CameraCaptures(rig, np.array([-25_000_000, -16_670_000, -8_330_000, 0]))
    apart_u, gaps_s = captures.seams_apart(0.004)
    assert apart_u.tolist() == u.tolist() and gaps_s[2] == pytest.approx(0.025)
    assert captures.seams_apart(0.01)[0].tolist() == [336.0]            # only cameras 0 and 3, 25 ms apart
    assert not len(CameraCaptures(rig, np.zeros(4, np.int64)).seams_apart(0.004)[0])


def test_the_sliver_of_a_robot_moved_across_a_seam_of_frames_apart_is_dropped():
    """Boxes measured on a free-running episode (seed 0, cameras 25 / 16.7 / 8.3 / 0 ms old): a
    robot whole in camera 0's older frame and again as a sliver in camera 3's, across their seam
    (u 336); the sliver goes, where the frames were captured apart only."""
    from cbc_perception.detector import HeightCue, drop_torn_slivers, panorama_measurements
    from cbc_perception.stitch import CameraCaptures
    rig = load_rig(None, "cpu")
    pano = rig.panorama
    free = CameraCaptures(rig, np.array([-25_000_000, -16_670_000, -8_330_000, 0]))
    triggered = CameraCaptures(rig, np.zeros(4, np.int64))
    whole, sliver = [324.9, 46.1, 332.0, 53.8], [334.8, 46.3, 337.9, 52.9]
    scores = np.array([0.9, 0.6])
    drop = lambda boxes, captures: drop_torn_slivers(np.array(boxes), scores[:len(boxes)], pano, captures, 0.004)[0]
    assert drop([whole, sliver], free).tolist() == [whole]
    assert drop([sliver, whole], free).tolist() == [whole]
    assert drop([whole, sliver], triggered).tolist() == [whole, sliver]
    # the wider box must lie beyond the seam, within the motion of 25 ms (2 + 4 rad/s x 25 ms = 10.1 px)
    assert drop([[337.0, 46.1, 344.0, 53.8], sliver], free).tolist() == [[337.0, 46.1, 344.0, 53.8], sliver]
    far_left = [316.0, 46.1, 323.5, 53.8]
    assert drop([far_left, sliver], free).tolist() == [far_left, sliver]
    # ... and be of about its rows: a shorter, farther robot's box is not the sliver's rest
    low = [324.9, 50.5, 332.0, 53.8]
    assert drop([low, sliver], free).tolist() == [low, sliver]
    # seam u 80, frames 8.3 ms apart: the motion reaches 2 + 4 rad/s x 8.3 ms = 4.7 px
    sliver_80 = [79.0, 46.0, 82.0, 53.5]
    for gap_px, dropped in ((3.0, True), (6.0, False)):
        near = [71.0 - gap_px, 46.0, 79.0 - gap_px, 54.0]
        assert (len(drop([near, sliver_80], free)) == 1) == dropped
    # two whole-looking boxes on the two sides stay (two robots side by side look the same)
    assert len(drop([[73.0, 46.1, 78.4, 53.0], [80.4, 46.2, 86.1, 53.7]], free)) == 2
    # detector_node's conversion drops it with the frames' capture times
    cue = HeightCue(0.25, 0.3, 0.2)
    assert len(panorama_measurements(np.array([whole, sliver]), scores, pano, height_cue=cue, captures=free)[0]) == 1
    assert len(panorama_measurements(np.array([whole, sliver]), scores, pano, height_cue=cue)[0]) == 2


def test_the_height_weight_fit_follows_the_two_noises():
    """Boxes of robots 2 m away with width and height noise: no height noise -> weight 1, no width
    noise -> weight 0, both noises alike in field angle -> about 0.5, its rms below both; boxes
    whose height is cut are left out."""
    from cbc_perception.detector import HeightCue, fit_height_weight
    pano = load_rig(None, "cpu").panorama
    cue = HeightCue(0.25, 0.3, 0.2, offset_px=1.0)
    true_rad = 2 * np.arcsin(0.15 / 2.0)
    width_px, height_px = true_rad / pano.rad_per_px, pano.focal_px * 0.25 / (2.0 - 0.15) + 1.0
    box = np.array([[300.0, 40.0, 300.0 + width_px, 40.0 + height_px]])
    step = 1e-3       # field angle per px of height, against per px of width
    rad_per_height_px = abs(cue.field_angles(box + [0, 0, 0, step], pano)[0] - true_rad) / step
    rng = np.random.default_rng(0)

    def boxes(width_noise_rad: float, height_noise_rad: float, n: int = 4000) -> np.ndarray:
        out = np.repeat(box, n, 0)
        out[:, 2] += rng.normal(0, width_noise_rad / pano.rad_per_px, n)
        out[:, 3] -= rng.normal(0, height_noise_rad / rad_per_height_px, n)   # taller reads nearer
        return out

    whole_px = np.full(4000, width_px)
    assert fit_height_weight(boxes(5e-3, 0.0), whole_px, pano, cue)[0] == pytest.approx(1.0, abs=0.02)
    assert fit_height_weight(boxes(0.0, 5e-3), whole_px, pano, cue)[0] == pytest.approx(0.0, abs=0.02)
    weight, figures = fit_height_weight(boxes(5e-3, 5e-3), whole_px, pano, cue)
    assert weight == pytest.approx(0.5, abs=0.06)
    assert figures["boxes"] == 4000 and figures["height_cut_boxes"] == 0
    assert figures["rms_by_mean_mrad"] < 0.8 * min(figures["rms_by_width_mrad"], figures["rms_by_height_mrad"])
    # a box whose top lies on the panorama's first row (its height cut) is left out
    cut_top = np.vstack([boxes(5e-3, 5e-3), [[300.0, 0.0, 300.0 + width_px, 40.0 + height_px]]])
    assert fit_height_weight(cut_top, np.append(whole_px, width_px), pano, cue)[1]["height_cut_boxes"] == 1


def test_partly_hidden_boxes_and_the_field_angle_of_a_box_height():
    from cbc_perception.detector import HeightCue, cutting_sides, fit_height_offset
    from cbc_sim.camera import unit_direction
    az = np.radians([0.0, 12.0, 40.0])                   # a wide box, one ending 0.4 deg from it, one far off
    angles = np.radians([20.0, 6.0, 6.0])
    bearings = unit_direction(az, np.zeros(3)).reshape(-1, 3)
    # gap to the wide one: 12 - 13 = -1 deg (overlap), and 40 - 13 = 27 deg
    counter_clockwise, clockwise = cutting_sides(bearings, angles)
    assert counter_clockwise.tolist() == [False, False, False] and clockwise.tolist() == [False, True, False]
    counter_clockwise, clockwise = cutting_sides(bearings, angles, gap_half_widths=10.0)
    assert counter_clockwise.tolist() == [False, False, False] and clockwise.tolist() == [False, True, True]
    # hand-computed: at 2 m, with H 0.25 m, l 0.3 m, the box spans tan 0.25 / 1.85 of the panorama
    pano = load_rig(None, "cpu").panorama
    cue = HeightCue(0.25, 0.3, 0.2, offset_px=1.5)
    height_px = pano.focal_px * 0.25 / (2.0 - 0.15) + 1.5
    box = np.array([[100.0, 40.0, 110.0, 40.0 + height_px]])
    assert cue.field_angles(box, pano)[0] == pytest.approx(2 * np.arcsin(0.15 / 2.0))
    assert cue.usable() and not HeightCue(0.25, 0.3, 0.3).usable()    # a camera above the robots' tops
    # the offset fitted back from such boxes and their whole widths (px of the true field angle)
    whole_px = np.full(3, 2 * np.arcsin(0.15 / 2.0) / pano.rad_per_px)
    assert fit_height_offset(np.repeat(box, 3, 0), whole_px, pano, cue) == pytest.approx(1.5)


def test_duplicate_boxes_keep_the_wider_copy_and_leave_neighbouring_robots_alone():
    from cbc_perception.detector import drop_duplicate_boxes
    from cbc_sim.camera import Panorama
    pano = Panorama(width_core_px=512, height_px=96, wrap_px=16)
    cut = [540.0, 40.0, 544.0, 60.0]                      # a robot cut by the right edge ...
    whole = [20.0, 40.0, 40.0, 60.0]                      # ... seen whole at the left end
    other = [38.0, 38.0, 60.0, 62.0]                      # a nearer robot, hiding the edge of the first
    boxes, scores = drop_duplicate_boxes(np.array([cut, whole, other]), np.array([0.9, 0.8, 0.7]), pano)
    assert boxes.tolist() == [whole, other] and scores.tolist() == [0.8, 0.7]
    # a second heatmap peak on one robot: a narrower box mostly inside its box (measured on the
    # committed detector: [376.1, 42.3, 391.9, 71.2] inside [378.0, 42.6, 406.0, 71.1])
    robot, second = [378.0, 42.6, 406.0, 71.1], [376.1, 42.3, 391.9, 71.2]
    boxes, scores = drop_duplicate_boxes(np.array([second, robot]), np.array([0.9, 0.5]), pano)
    assert boxes.tolist() == [robot] and scores.tolist() == [0.5]
    # no wrap margin: the copies at the two ends are two robots
    flat = Panorama(width_core_px=512, height_px=96, wrap_px=0)
    assert len(drop_duplicate_boxes(np.array([cut, whole]), np.array([0.9, 0.8]), flat)[0]) == 2
    assert len(drop_duplicate_boxes(np.array([second, robot]), np.array([0.9, 0.5]), flat)[0]) == 1
    assert drop_duplicate_boxes(np.zeros((0, 4)), np.zeros(0), pano)[0].shape == (0, 4)


def test_fragments_beside_a_robot_or_on_the_edge_are_dropped_and_a_lone_far_robot_is_kept():
    """Slivers the detector puts beside a robot or where the panorama edge cuts one would put
    that robot 5-20 m away; a small box on its own (a far robot) is a real measurement."""
    from cbc_perception.detector import drop_fragments, panorama_measurements
    from cbc_sim.camera import Panorama
    pano = Panorama(width_core_px=512, height_px=96, wrap_px=16)
    robot = [305.0, 41.0, 339.0, 77.0]                   # a near robot, 34 x 36 px
    beside = [340.5, 47.0, 342.5, 57.0]                  # a 2 px sliver 1.5 px right of it
    inside = [306.0, 45.0, 308.0, 60.0]                  # a sliver inside its box
    at_edge = [-0.5, 45.0, 0.5, 60.0]                    # cut by the left edge of the panorama
    wrapped = [520.0, 45.0, 527.5, 53.0]                 # a robot in the right wrap columns ...
    across_seam = [16.5, 46.0, 18.0, 52.0]               # ... and a sliver beside its copy at 8-15.5 px
    far = [100.0, 48.0, 102.5, 54.0]                     # a lone robot 4 m away: 2.5 x 6 px
    above = [341.0, 10.0, 343.0, 20.0]                   # narrow, near the robot's box, but not beside it
    boxes = np.array([robot, beside, inside, at_edge, far, above])
    kept, scores = drop_fragments(boxes, np.arange(6.0), pano)
    assert kept.tolist() == [robot, far, above] and scores.tolist() == [0.0, 4.0, 5.0]
    seam, _ = drop_fragments(np.array([wrapped, across_seam]), np.ones(2), pano)
    assert seam.tolist() == [wrapped]
    # measured on the committed detector: 2.4 x 4.6 px (aspect 0.52) touching a robot's box
    near, peeking = [9.5, 42.2, 38.5, 72.4], [38.6, 47.2, 41.0, 51.8]
    assert drop_fragments(np.array([near, peeking]), np.ones(2), pano)[0].tolist() == [near]
    # measured: a robot 1.1 m away peeking 2.1 px wide out behind a nearer one, 2.1 px from its box;
    # 17 px tall, so not a far robot, whose box that narrow would be a few pixels tall
    behind = [64.9, 46.0, 67.0, 63.2]
    nearer = [69.1, 38.5, 110.9, 85.8]
    assert drop_fragments(np.array([nearer, behind]), np.ones(2), pano)[0].tolist() == [nearer]
    assert drop_fragments(np.array([behind]), np.ones(1), pano)[0].tolist() == []
    assert drop_fragments(np.array([behind]), np.ones(1), pano, tall_px=20.0)[0].tolist() == [behind]
    assert len(drop_fragments(boxes, np.arange(6.0), pano, max_aspect=0.0)[0]) == 6
    assert drop_fragments(np.zeros((0, 4)), np.zeros(0), pano)[0].shape == (0, 4)
    # the detector node's conversion drops them too, and gives one measurement per box kept
    kept, _, bearings, angles = panorama_measurements(boxes, np.ones(6), pano)
    assert len(kept) == len(bearings) == len(angles) == 3


def test_width_calibration_undoes_a_width_dependent_bias():
    from cbc_perception.detector import calibrate_box_widths, calibrated_widths, fit_width_calibration
    rng = np.random.default_rng(0)
    true_w = rng.uniform(4.0, 60.0, 2000)
    # the size head draws mid-sized robots 20% too wide and small ones 5% too narrow
    pred_w = true_w * np.where(true_w > 20.0, 1.2, 0.95) * rng.normal(1.0, 0.02, true_w.size)
    knots = fit_width_calibration(pred_w, true_w)
    assert len(knots) == 8 and all(a[0] < b[0] for a, b in zip(knots, knots[1:]))
    assert abs(knots[0][1] - 1 / 0.95) < 0.02 and abs(knots[-1][1] - 1 / 1.2) < 0.02
    fixed = calibrated_widths(pred_w, knots)
    far_from_step = np.abs(true_w - 20.0) > 5.0
    assert np.median(np.abs(fixed / true_w - 1)[far_from_step]) < 0.02
    boxes = np.array([[100.0, 10.0, 124.0, 40.0]])
    out = calibrate_box_widths(boxes, [[24.0, 0.5]])            # ratio 0.5 everywhere: half as wide
    assert out.tolist() == [[106.0, 10.0, 118.0, 40.0]]        # centre and rows kept
    assert calibrate_box_widths(boxes, []).tolist() == boxes.tolist()
    assert fit_width_calibration(pred_w[:19], true_w[:19]) == []  # too few boxes: no calibration
    assert len(fit_width_calibration(pred_w[:50], true_w[:50])) == 2


def test_a_detector_applies_the_width_calibration_stored_in_its_file(tmp_path):
    import json
    import shutil
    from cbc_perception.onnx_runtime import set_metadata
    model = tmp_path / "detector.onnx"
    shutil.copy(REPO / "models" / "detector_cpu.onnx", model)
    rig = load_rig(None, "cpu")
    renderer = Renderer(rig, RobotParams(), 0, RenderOptions(randomize=False, noise_std=0.0))
    frames, _, _ = renderer.render(np.zeros(2), 0.0, np.array([[0.9, 0.3]]), np.array([1]))
    pano, _ = Stitcher(rig).stitch(list(frames))
    set_metadata(model, {"width_calibration": "[]"})
    before = OnnxDetector(model)
    raw, _ = before.detect(pano)
    assert before.width_calibration == [] and len(raw) == 1
    set_metadata(model, {"width_calibration": json.dumps([[10.0, 0.5]])})
    after = OnnxDetector(model)
    assert after.model.meta["cbc_model"] == "detector"            # the other metadata is kept
    boxes, _ = after.detect(pano)
    assert np.allclose(boxes[:, 2] - boxes[:, 0], 0.5 * (raw[:, 2] - raw[:, 0]))
    assert np.allclose(after.detect(pano, calibrated=False)[0], raw)
    bad = tmp_path / "not_a_model.onnx"
    bad.write_text("nothing")
    with pytest.raises(InputError, match="not_a_model.onnx.*not a loadable ONNX model"):
        set_metadata(bad, {"width_calibration": "[]"})
    assert bad.read_text() == "nothing"


def test_whole_robot_widths_are_the_subtended_width_and_nan_where_a_box_cannot_show_it():
    from cbc_perception.scenes import boxes_from_ids, whole_robot_widths_px
    from cbc_sim.camera import subtended_angle_rad
    rig = load_rig(None, "cpu")
    pano, robot = rig.panorama, RobotParams()
    rel_xy = np.array([[1.2, 0.0], [2.5, 0.05], [0.0, 2.0]])        # robot 1 hides behind robot 0
    boxes = np.array([[250.0, 40, 282, 70], [262.0, 45, 270, 55], [120.0, 44, 134, 58], [0.0, 44, 5, 58]])
    widths = whole_robot_widths_px(pano, boxes, np.array([0, 1, 2, 2]), rel_xy, robot.diameter_m)
    assert widths[0] == pytest.approx(subtended_angle_rad(1.2, robot.diameter_m) / pano.rad_per_px)
    assert np.isnan(widths[1]) and np.isfinite(widths[2]) and np.isnan(widths[3])   # hidden; whole; cut by the edge
    # a rendered robot alone: its pixel-extent label box is the robot's width to within the
    # rasterisation's pixel (0.6-0.9 px wider on average)
    images, ids, _ = Renderer(rig, robot, 0, RenderOptions(randomize=False, noise_std=0.0)).render(
        np.zeros(2), 0.0, np.array([[0.3, 1.4]]))
    box, owner = boxes_from_ids(Stitcher(rig).stitch_ids(ids))
    whole = whole_robot_widths_px(pano, box, owner, np.array([[0.3, 1.4]]), robot.diameter_m)
    assert -0.5 < (box[0, 2] - box[0, 0]) - whole[0] < 1.5


def test_cbc_detector_calibrate_stores_knots_in_the_model(tmp_path, capsys):
    import shutil
    from cbc_perception import detector_cli
    model = tmp_path / "detector.onnx"
    shutil.copy(REPO / "models" / "detector_cpu.onnx", model)
    assert detector_cli.main(["calibrate", "--model", str(model), "--scenes", "30", "--quiet"]) == 0
    assert "width calibration ->" in capsys.readouterr().out
    knots = OnnxDetector(model).width_calibration
    # fitted to the robots' physical widths, which the pixel-extent labels the detector learned
    # overstate by under a pixel: every knot a little under 1, most at the narrow end
    assert len(knots) >= 2 and all(0.8 < r < 1.05 for _, r in knots) and knots[0][1] < knots[-1][1]
    # and the box height's offset from the robots' geometric height (1.14 px on 300 scenes)
    assert 0.5 < OnnxDetector(model).height_offset_px < 2.0
    assert detector_cli.main(["calibrate", "--model", str(tmp_path / "none.onnx"), "--scenes", "3", "--quiet"]) == 2
    assert "none.onnx" in capsys.readouterr().err


@pytest.mark.parametrize("stride", [2, 4])
def test_detector_targets_decode_back_to_their_boxes(stride):
    """encode_targets and decode agree on the output grid at either stride: the target
    maps, read as a network output, give back the boxes they were made from."""
    from cbc_perception.detector import decode, encode_targets
    boxes = np.array([[100.3, 20.7, 108.9, 31.2], [300.0, 40.0, 305.5, 46.0], [10.2, 5.1, 70.8, 90.4]])
    t = encode_targets([boxes], 96 // stride, 544 // stride, stride)
    heat = np.clip(t[:, :1], 1e-6, 1 - 1e-6)
    raw = np.concatenate([np.log(heat / (1 - heat)), t[:, 1:5]], 1)
    found, scores = decode(raw, 0.5, 16, stride)[0]
    assert len(found) == 3 and np.all(scores > 0.99)
    order = np.argsort(found[:, 0])
    assert np.allclose(found[order], boxes[np.argsort(boxes[:, 0])], atol=1e-4)


@pytest.mark.parametrize("stride", [2, 4])
def test_mirrored_targets_decode_to_the_mirrored_boxes(stride):
    """The training's mirror augmentation: the targets flipped with the image decode to the
    boxes mirrored in the image (x -> W - x), to the sub-pixel."""
    import torch
    from cbc_perception.detector import decode, encode_targets
    from cbc_perception.detector_cli import flip_targets
    width = 544
    boxes = np.array([[100.3, 20.7, 108.9, 31.2], [300.0, 40.0, 305.5, 46.0], [10.2, 5.1, 70.8, 90.4]])
    t = flip_targets(torch.from_numpy(encode_targets([boxes], 96 // stride, width // stride, stride))).numpy()
    heat = np.clip(t[:, :1], 1e-6, 1 - 1e-6)
    found, _ = decode(np.concatenate([np.log(heat / (1 - heat)), t[:, 1:5]], 1), 0.5, 16, stride)[0]
    mirrored = np.stack([width - boxes[:, 2], boxes[:, 1], width - boxes[:, 0], boxes[:, 3]], -1)
    assert np.allclose(found[np.argsort(found[:, 0])], mirrored[np.argsort(mirrored[:, 0])], atol=1e-4)


def test_detector_rejects_an_unknown_output_stride():
    with pytest.raises(ValueError, match="output_stride must be 2 or 4, got 8"):
        build_net(DetectorConfig(output_stride=8))


def test_detector_input_is_resized_to_the_model_size():
    config = DetectorConfig.profile("cpu")
    x = to_input(np.zeros((config.input_height * 2, config.input_width * 2, 3), np.uint8), config)
    assert x.shape == (3, config.input_height, config.input_width) and x.dtype == np.float32


def test_label_heatmap_peaks_at_the_projected_pixel_with_width_lambda_over_distance():
    rig = load_rig(None, "cpu")
    h, w = rig.attention_size
    robot = RobotParams()
    for d in (0.8, 1.6, 2.5):
        (u, v, dist), *_ = project_neighbours(rig, np.zeros(2), 0.0, np.array([[d, 0.0]]), robot)
        assert dist == pytest.approx(d)
        assert u == pytest.approx(w / 2, abs=0.6)           # straight ahead: the middle column
        heat = gaussian_heatmap((h, w), [(u, v, dist)], lam=20.0)
        r, c = np.unravel_index(np.argmax(heat), heat.shape)
        assert abs(c + 0.5 - u) <= 0.5 and abs(r + 0.5 - v) <= 0.5
        sigma = 20.0 / d / 6.0
        row = heat[r]
        above_half = (row > 0.5).sum()
        assert abs(above_half - 2.355 * sigma) <= 1.5      # full width at half maximum, in pixels


def test_labels_for_a_bag_without_camera_frames_list_what_is_missing(tmp_path):
    with BagWriter(tmp_path / "odom_only") as bag:
        bag.write_msg("/robot_0/odom", 0, odometry_msg(0, "robot_0/base_link", np.zeros(2), 0.0, np.zeros(3)))
    with pytest.raises(InputError, match=r"field 'topics': missing /swarm/ground_truth .*; /robot_<i>/camera_<k>/image_raw"):
        make_labels(tmp_path / "odom_only", None, tmp_path / "labels", progress=False)
    assert not (tmp_path / "labels").exists()


def test_a_missing_model_file_names_the_command_that_makes_it(tmp_path):
    with pytest.raises(InputError, match=r"model file not found; make it with `cbc detector train"):
        OnnxDetector(tmp_path / "none.onnx")
    with pytest.raises(InputError, match=r"model file not found; make it with `cbc attention train"):
        OnnxAttention(tmp_path / "none.onnx")


def test_labels_of_free_running_cameras_lie_where_each_camera_saw_its_robot(tmp_path):
    """A robot spinning at 3 rad/s with a neighbour standing by; its four cameras free-running
    (frames captured 25, 16.7, 8.3 and 0 ms before each 30-Hz period's newest, each written when
    it came in), the ground truth at 100 Hz on its own clock, as motion capture gives it.  Every
    period makes one sample, stamped with the newest frame, and the neighbour's label lies on
    the neighbour as the stitched frames show it (up to 75 mrad, 5 px, from where it is at the
    panorama's stamp)."""
    from cbc_sim.ros_convert import image_msg, swarm_state_msg
    rig = load_rig(None, "cpu")
    pano, w = rig.panorama, rig.attention_size[1]
    robot = RobotParams()
    renderer = Renderer(rig, robot, 0, RenderOptions(noise_std=0.0))
    omega, delays_s, neighbour = 3.0, np.array([0.025, 1 / 60, 1 / 120, 0.0]), np.array([1.0, 0.8])
    periods = [0.1 + k / 30 for k in range(12)]
    drawn_at = []                     # per period: the neighbour's column in the stitched frames, attention px
    with BagWriter(tmp_path / "bag") as bag:
        for t in np.arange(0.0, 0.6, 0.01):                     # motion capture, 100 Hz
            t_ns = int(round(t * 1e9))
            bag.write_msg("/swarm/ground_truth", t_ns, swarm_state_msg(
                t_ns, [0, 1], np.array([[0.0, 0.0], neighbour]), np.array([omega * t, 0.0]), np.zeros((2, 2)),
                np.array([omega, 0.0]), np.zeros(2, int), np.array([[0, 1], [0, 0]])))
        for t in periods:
            ids = []
            for k, cam in enumerate(rig.cameras):
                s_ns = int(round((t - delays_s[k]) * 1e9))
                img, idbuf, _ = renderer.render(np.zeros(2), omega * s_ns * 1e-9, neighbour[None], np.array([1]), [k])
                ids.append(idbuf[0])
                bag.write_msg(f"/robot_0/{cam.topic}", s_ns + 4_000_000 + k * 1_000_000,
                              image_msg(img[0], s_ns, f"robot_0/{cam.name}_optical"))
            cols = np.nonzero((Stitcher(rig).stitch_ids(ids) == 2).any(axis=0))[0] + 0.5
            angle = np.angle(np.mean(np.exp(2j * np.pi * cols / pano.width_core_px)))      # circular mean
            drawn_at.append(angle % (2 * np.pi) / (2 * np.pi) * pano.width_core_px * w / pano.width_px)
    make_labels(tmp_path / "bag", None, tmp_path / "labels", progress=False)
    labels = np.load(tmp_path / "labels" / "labels.npz")
    assert labels["stamp_ns"].tolist() == [int(round(t * 1e9)) for t in periods]
    assert (labels["n_truth"] == 1).all() and (labels["robot"] == 0).all()
    core_att_px = pano.width_core_px * w / pano.width_px
    def apart_px(a, b):
        return abs(np.angle(np.exp(2j * np.pi * (a - b) / core_att_px))) * core_att_px / (2 * np.pi)

    off_px, lagged = [], 0
    for t, heat, drawn in zip(periods, labels["heat_truth"].astype(np.float32), drawn_at):
        off_px.append(apart_px(np.argmax(heat.max(axis=0)) + 0.5, drawn))
        (u_now, _, _), *_ = project_neighbours(rig, np.zeros(2), omega * t, neighbour[None], robot)
        lagged += apart_px(u_now, drawn) > 3
    # measured: 0-0.5 px (the peak's whole-pixel column), 0.65 px once, the neighbour on a seam
    # between two cameras, drawn from two capture times and labelled at their mean (1.35 px at
    # the centre's camera's time)
    assert np.median(off_px) <= 0.5 and max(off_px) <= 1.0, off_px
    assert lagged >= 3, lagged    # samples where the panorama's stamp would have put the label 3+ px off
