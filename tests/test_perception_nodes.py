"""stitcher_node -> detector_node -> attention_node as real processes on a short recorded bag
of rendered camera frames (with one frame of the wrong size, which must be dropped), from
free-running cameras: each camera's frames are stamped 2 ms after the previous camera's, and
each detection carries its own camera's stamp (from the stitcher's panorama_stamps)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cbc_sim.bag import BagWriter, open_bag, read_messages
from cbc_sim.camera import load_rig
from cbc_sim.kinematics import rotate
from cbc_sim.params import SimParams
from cbc_perception.stitch import box_capture_stamps_ns, camera_of_bearing
from cbc_sim.render import Renderer, RenderOptions
from cbc_sim.ros_convert import image_array, image_msg, stamp_to_ns
from cbc_sim.scenarios import make_swarm

from conftest import REPO, play_bag_into_nodes

OBSERVER = 1
FRAMES = 15
BAD_FRAME = 7            # camera_2 of this frame has the wrong size
FRAME_PERIOD_NS = 200_000_000
CAMERA_PHASE_NS = 2_000_000   # camera k's frames are stamped k times this after camera 0's


def write_camera_bag(path) -> dict:
    """Frames of robot_1's four cameras at 5 Hz; returns the start of each frame period (camera
    0's stamp) -> true azimuths (rad, body frame) of the others."""
    sim = SimParams()
    sim.scenario.name = "two_groups"
    swarm = make_swarm(sim.validate(), 1, np.random.default_rng(4))
    rig = load_rig(None, "cpu")
    renderer = Renderer(rig, sim.robot, 0, RenderOptions(noise_std=2.0))
    truth = {}
    with BagWriter(path) as bag:
        for k in range(FRAMES):
            t_ns = k * FRAME_PERIOD_NS
            pos, yaw = swarm.pos[0], swarm.yaw[0]
            others = [j for j in range(swarm.n_agents) if j != OBSERVER]
            images, _, _ = renderer.render(pos[OBSERVER], yaw[OBSERVER], pos[others], np.array(others))
            rel = rotate(pos[others] - pos[OBSERVER], -yaw[OBSERVER])
            truth[t_ns] = np.arctan2(rel[:, 1], rel[:, 0])
            for c, (cam, img) in enumerate(zip(rig.cameras, images)):
                if k == BAD_FRAME and cam.name.endswith("2"):
                    img = img[:-4]
                stamp_ns = t_ns + c * CAMERA_PHASE_NS
                bag.write_msg(f"/robot_{OBSERVER}/{cam.topic}", stamp_ns,
                              image_msg(img, stamp_ns, f"robot_{OBSERVER}/camera_{cam.name[-1]}"))
            for _ in range(6):                   # 6 sim steps of 1/30 s per frame
                cmd, _ = swarm.expert_command()
                swarm.step(cmd)
    return truth


def test_stitcher_detector_attention_nodes_on_a_bag(ros_processes, tmp_path):
    truth = write_camera_bag(tmp_path / "frames")
    ns = f"/robot_{OBSERVER}"
    topics = [f"{ns}/panorama", f"{ns}/panorama_stamps", f"{ns}/detections", f"{ns}/attention", f"{ns}/selected"]
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(tmp_path / "out"), "topics": topics,
                                                    "use_sim_time": True})
    common = {"use_sim_time": True}
    ros = ["-r", f"__ns:={ns}"]
    # wait_s far beyond the frame period: every panorama must come from a complete set of
    # frames, not from the wait for a late camera (free-running cameras never share a stamp)
    stitcher = ros_processes("cbc_perception", "stitcher_node", {**common, "wait_s": 2.0}, ros_args=ros)
    detector = ros_processes("cbc_perception", "detector_node",
                             {**common, "model": str(REPO / "models" / "detector_cpu.onnx")}, ros_args=ros)
    attention = ros_processes("cbc_perception", "attention_node",
                              {**common, "model": str(REPO / "models" / "attention_cpu.onnx")}, ros_args=ros)
    for topic in topics:     # the recorder connected to every node's output before the first frame
        rec.wait_for_output(f"publisher(s) on {topic}", timeout_s=60)
    player = ros_processes("cbc_sim", "player_node", {"bag": str(tmp_path / "frames"), "startup_wait_s": 3.0,
                                                      "wait_for_subscribers": True})
    assert player.wait(timeout=90) == 0, player.output()
    time.sleep(1.5)
    for p in (stitcher, detector, attention, rec):
        p.interrupt()
        assert p.wait(timeout=10) == 0, p.output()
    assert "camera_2/image_raw: dropped a frame" in stitcher.output()

    reader = open_bag(tmp_path / "out")
    got = {t: [] for t in topics}
    for topic, _, msg in read_messages(reader, topics):
        got[topic].append(msg)
    reader.close()
    panoramas = {stamp_to_ns(m.header.stamp): m for m in got[f"{ns}/panorama"]}
    # each frame period's four frames become a panorama stamped with the newest (the last
    # camera's); allowed losses: the broken frame and, since images travel best-effort, the first
    # ones while the chain's connections come up.  After the broken frame, camera 3's frame of
    # that period may join the others' next ones, under camera 2's stamp (within a period).
    period_of = {t + c * CAMERA_PHASE_NS: t for t in truth for c in range(4)}
    assert set(panoramas) <= set(period_of) and len(panoramas) >= FRAMES - 3, sorted(panoramas)
    assert sum(t - period_of[t] == 3 * CAMERA_PHASE_NS for t in panoramas) >= FRAMES - 4, sorted(panoramas)
    assert all(m.encoding == "rgb8" and m.header.frame_id == f"robot_{OBSERVER}/base_link" for m in panoramas.values())
    camera_stamps = {stamp_to_ns(m.header.stamp): [stamp_to_ns(c) for c in m.camera_stamps]
                     for m in got[f"{ns}/panorama_stamps"]}
    assert set(panoramas) <= set(camera_stamps)
    for t in panoramas:                                  # the frames it was made of, the newest its stamp
        assert max(camera_stamps[t]) == t and all(c in period_of for c in camera_stamps[t]), camera_stamps[t]
    detections = {stamp_to_ns(m.header.stamp): m for m in got[f"{ns}/detections"]}
    assert set(detections) == set(panoramas)            # one DetectionArray per panorama, stamped like it
    rig = load_rig(None, "cpu")
    errors, cameras_seen = [], set()
    for t, m in detections.items():
        for d in m.detections:
            box = np.array([[d.u_min_px, d.v_min_px, d.u_max_px, d.v_max_px]])
            # its own camera's capture time (the middle of two cameras' for a box across their seam)
            assert stamp_to_ns(d.header.stamp) == box_capture_stamps_ns(rig, box, camera_stamps[t])[0]
            camera = int(camera_of_bearing(rig, np.array([d.bearing.x, d.bearing.y, d.bearing.z])))
            if stamp_to_ns(d.header.stamp) == camera_stamps[t][camera]:
                cameras_seen.add(camera)
            az = np.arctan2(d.bearing.y, d.bearing.x)
            assert abs(np.linalg.norm([d.bearing.x, d.bearing.y, d.bearing.z]) - 1) < 1e-6 and d.field_angle_rad > 0
            errors.append(np.degrees(np.abs(np.angle(np.exp(1j * (truth[period_of[t]] - az)))).min()))
    assert len(cameras_seen) >= 2, cameras_seen       # stamps that differ within one panorama
    # each detection's field angle is the core's for its panorama and camera stamps, with the
    # model's calibrated height weight (field_angle_height_weight -1)
    from cbc_perception.detector import panorama_measurements
    from cbc_perception.detector_cli import OnnxDetector
    from cbc_perception.stitch import CameraCaptures
    model = OnnxDetector(REPO / "models" / "detector_cpu.onnx")
    robot = SimParams().robot
    cue = model.height_cue(rig, robot.height_m, robot.diameter_m)
    assert cue.height_weight > 0
    for t, m in detections.items():
        image = image_array(panoramas[t], (rig.panorama.height_px, rig.panorama.width_px), "rgb8")
        angles = panorama_measurements(*model.detect(image), rig.panorama, height_cue=cue,
                                       captures=CameraCaptures(rig, np.array(camera_stamps[t], np.int64)))[3]
        assert sorted(d.field_angle_rad for d in m.detections) == pytest.approx(sorted(angles), rel=1e-6)   # float32 in the message
    assert errors and np.median(errors) < 3.0, f"detection bearings off by {np.median(errors):.1f} deg (median)"
    maps = {stamp_to_ns(m.header.stamp): m for m in got[f"{ns}/attention"]}
    assert set(maps) == set(panoramas) and all(m.encoding == "32FC1" for m in maps.values())
    selected = {stamp_to_ns(m.header.stamp): m for m in got[f"{ns}/selected"]}
    assert set(selected) == set(detections)
    for t, m in selected.items():
        boxes = {(d.u_min_px, d.v_min_px) for d in detections[t].detections}
        assert all((d.u_min_px, d.v_min_px) in boxes for d in m.detections)   # a subset of that frame's detections
    assert sum(len(m.detections) for m in selected.values()) > 0


def test_the_detector_says_when_panoramas_come_without_their_camera_stamps(ros_processes, tmp_path):
    """Panoramas alone (a bag, or a stitcher that does not publish panorama_stamps): by default
    the detector waits for their stamps, publishes nothing and says why and what to set;
    camera_stamps:=false detects them at once, each detection stamped like its panorama."""
    sim = SimParams()
    sim.scenario.name = "two_groups"
    swarm = make_swarm(sim.validate(), 1, np.random.default_rng(4))
    rig = load_rig(None, "cpu")
    images, _, _ = Renderer(rig, sim.robot, 0, RenderOptions()).render(
        swarm.pos[0, OBSERVER], swarm.yaw[0, OBSERVER], np.delete(swarm.pos[0], OBSERVER, axis=0))
    from cbc_perception.stitch import Stitcher
    panorama, _ = Stitcher(rig).stitch(list(images))
    ns = f"/robot_{OBSERVER}"
    with BagWriter(tmp_path / "panoramas") as bag:
        for k in range(30):
            t_ns = 100_000_000 + k * 33_333_333
            bag.write_msg(f"{ns}/panorama", t_ns, image_msg(panorama, t_ns, f"robot_{OBSERVER}/base_link"))
    # both detectors at once, fed by one playback: detector_<on|off>, output detections_<on|off>
    names = {True: "on", False: "off"}
    nodes = [("cbc_perception", "detector_node",
              {"camera_stamps": use_stamps, "model": str(REPO / "models" / "detector_cpu.onnx")},
              ["-r", f"__ns:={ns}", "-r", f"__node:=detector_{name}", "-r", f"detections:=detections_{name}"])
             for use_stamps, name in names.items()]
    detectors, got = play_bag_into_nodes(ros_processes, tmp_path / "panoramas", nodes,
                                         [f"{ns}/detections_{name}" for name in names.values()], tmp_path / "out",
                                         startup_wait_s=2.0)
    outputs = {use_stamps: (got[f"{ns}/detections_{name}"], detector.output())
               for (use_stamps, name), detector in zip(names.items(), detectors)}
    waited, log = outputs[True]
    assert not waited and "wait for their `panorama_stamps`" in log and "camera_stamps:=false" in log, log[-2000:]
    detected, _ = outputs[False]
    assert len(detected) >= 25 and any(m.detections for m in detected)
    assert all(d.header.stamp == m.header.stamp for m in detected for d in m.detections)
