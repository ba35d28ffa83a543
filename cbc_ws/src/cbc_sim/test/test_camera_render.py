"""Camera model, panorama geometry and the renderer's projections."""

import numpy as np
import pytest

from cbc_sim.camera import load_rig
from cbc_sim.errors import InputError
from cbc_sim.params import RobotParams
from cbc_sim.render import Renderer


@pytest.fixture(scope="module")
def rig():
    return load_rig(profile="cpu")


def test_robot_at_known_pose_appears_at_expected_pixel(rig):
    renderer = Renderer(rig, RobotParams())
    # Observer at (1, 2) facing +y (yaw 90 deg); a robot 1.5 m straight ahead of it is at
    # world (1, 3.5) and must be centred in camera 0; one 1.5 m to its left (world (-0.5, 2))
    # is centred in camera 1 (yaw 90 deg in the body frame).
    images, ids, labels = renderer.render(np.array([1.0, 2.0]), np.pi / 2,
                                          np.array([[1.0, 3.5], [-0.5, 2.0]]), np.array([1, 2]))
    by_robot = {lab.robot: lab for lab in labels if lab.visible_px > 0}
    cam = rig.cameras[0]
    for robot, camera in ((1, 0), (2, 1)):
        lab = by_robot[robot]
        assert lab.camera == camera
        u, v = lab.center_px
        # Centre at mid-height (0.125 m) seen from 0.2 m: v = cy + fy * 0.075 / 1.5.
        assert u == pytest.approx(cam.cx_px, abs=0.5)
        assert v == pytest.approx(cam.cy_px + cam.fy_px * 0.075 / 1.5, abs=0.5)
        # Width of a 0.3 m robot at 1.5 m: about fx * 0.3 / 1.5 pixels.
        u0, _, u1, _ = lab.visible_box_px
        assert u1 - u0 == pytest.approx(cam.fx_px * 0.3 / 1.5, abs=2.0)
        assert (ids[camera] == robot + 1).sum() == lab.visible_px


def test_occluded_robot_is_labelled_invisible(rig):
    renderer = Renderer(rig, RobotParams())
    _, _, labels = renderer.render(np.zeros(2), 0.0, np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([1, 2]))
    vis = {lab.robot: lab.visible_px for lab in labels}
    assert vis[1] > 0 and vis[2] == 0


def test_panorama_column_round_trip_and_directions(rig):
    pano = rig.panorama
    az = np.linspace(-np.pi + 1e-6, np.pi - 1e-6, 41)
    assert np.allclose(pano.azimuth(pano.column(az)), az)
    assert pano.column(0.0) == pytest.approx(pano.wrap_px + pano.width_core_px / 2)
    # Left of the robot (az = +90 deg) is left of centre in the panorama.
    assert pano.column(np.pi / 2) < pano.column(0.0) < pano.column(-np.pi / 2)
    d = np.array([[1.0, 1.0, -0.2]])
    u, v = pano.pixel(d)
    assert np.allclose(pano.bearing(u, v), d / np.linalg.norm(d))


def test_camera_file_errors_name_the_field(tmp_path):
    bad = tmp_path / "cams.yaml"
    bad.write_text("profiles: {cpu: {intrinsics: {width_px: 10}, panorama: {}, attention_input: {}}}\ncameras: []\n")
    with pytest.raises(InputError, match="cameras"):
        load_rig(bad, "cpu")
    with pytest.raises(InputError, match="no profile 'jetson'"):
        load_rig(None, "jetson")
    bad.write_text("cameras: [\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_rig(bad, "cpu")


def test_free_running_cameras_draw_the_world_at_their_capture_time(rig):
    """SimWorld(camera_delays_s=...): camera k's frame is stamped its delay before the step and
    drawn from the poses of that time (linear between the last two steps); bad delays are
    refused by name."""
    from cbc_sim.errors import ConfigError
    from cbc_sim.kinematics import wrap_angle
    from cbc_sim.params import SimParams
    from cbc_sim.render import RenderOptions
    from cbc_sim.sim_world import SimWorld
    params = SimParams()
    params.scenario.name = "two_groups"
    params.validate()
    delays_s = [0.025, 0.0, 0.0125, 0.03]
    world = SimWorld(params, 2, rig, RenderOptions(noise_std=0.0), camera_delays_s=delays_s)
    for _ in range(3):
        world.step()
    pos0, yaw0 = world.previous_pose
    images = world.outputs().images
    stamps = {topic: msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for topic, msg in images}
    for k, cam in enumerate(rig.cameras):
        assert stamps[f"/robot_0/{cam.topic}"] == world.stamp_ns - round(delays_s[k] * 1e9)
    k = 3
    w = 1.0 - delays_s[k] / params.dt_s
    pos = pos0 + w * (world.swarm.pos[0] - pos0)
    yaw = wrap_angle(yaw0 + w * wrap_angle(world.swarm.yaw[0] - yaw0))
    expected = Renderer(rig, params.robot, 2, RenderOptions(noise_std=0.0)).render(pos[0], float(yaw[0]), pos[1:],
                                                                                 np.arange(1, len(pos)), [k])[0][0]
    got = dict(images)[f"/robot_0/{rig.cameras[k].topic}"]
    assert np.array_equal(np.frombuffer(bytes(got.data), np.uint8).reshape(expected.shape), expected)
    at_step = Renderer(rig, params.robot, 2, RenderOptions(noise_std=0.0)).render(
        world.swarm.pos[0, 0], float(world.swarm.yaw[0, 0]), world.swarm.pos[0, 1:], np.arange(1, len(pos)), [k])[0][0]
    assert not np.array_equal(at_step, expected)          # the robots moved in those 30 ms
    for bad in ([0.01, 0.02], [-0.001], [params.dt_s], [np.nan]):
        with pytest.raises(ConfigError, match="camera_delays_s"):
            SimWorld(params, 2, rig, camera_delays_s=bad)


def test_cbc_sim_record_writes_free_running_cameras_frames_at_their_capture_stamps(tmp_path):
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.errors import ConfigError
    from cbc_sim.params import SimParams
    from cbc_sim.record import record_expert_bag
    from cbc_sim.ros_convert import stamp_to_ns
    params = SimParams()
    params.scenario.name = "two_groups"
    record_expert_bag(tmp_path / "bag", params, 0.5, frame_rate_hz=10.0, progress=False,
                      camera_delays_ms=[25.0, 0.0, 12.5, 5.0])
    reader = open_bag(tmp_path / "bag")
    lags_ms = {}
    for topic, t_ns, msg in read_messages(reader, [f"/robot_0/camera_{k}/image_raw" for k in range(4)]):
        if t_ns > 0:                     # the first step has nothing before it: all at 0
            lags_ms.setdefault(topic.split("/")[2][-1], set()).add(round((t_ns - stamp_to_ns(msg.header.stamp)) * 1e-6, 3))
    reader.close()
    assert lags_ms == {"0": {25.0}, "1": {0.0}, "2": {12.5}, "3": {5.0}}, lags_ms
    with pytest.raises(ConfigError, match="--camera-delays-ms"):
        record_expert_bag(tmp_path / "bad", params, 0.5, progress=False, camera_delays_ms=[40.0])
    assert not (tmp_path / "bad").exists()
