"""Pairing two topics' messages by stamp (cbc_perception.stamp_pairs.StampPairs), and which
camera a panorama direction comes from (stitch.camera_of_bearing)."""

from __future__ import annotations

import numpy as np
import pytest

from cbc_perception.stamp_pairs import StampPairs
from cbc_perception.stitch import CameraCaptures, box_capture_gaps_ns, box_capture_stamps_ns, camera_of_bearing
from cbc_sim.camera import load_rig

MS = 1_000_000


def test_either_order_pairs_once_and_the_reference_stays_for_a_resend():
    pairs = StampPairs()
    assert pairs.add_waiting(10 * MS, "panorama 10") is None          # its stamps come after it
    assert pairs.add_reference(10 * MS, "stamps 10") == "panorama 10"
    assert pairs.add_reference(10 * MS, "stamps 10") is None          # nothing waits any more
    assert pairs.add_reference(20 * MS, "stamps 20") is None          # stamps before their panorama
    assert pairs.add_waiting(20 * MS, "panorama 20") == "stamps 20"
    assert pairs.add_waiting(20 * MS, "panorama 20 again") == "stamps 20"   # lockstep's re-send
    assert not pairs.waiting


def test_what_never_pairs_is_forgotten_and_bounded():
    pairs = StampPairs(keep_s=1.0, max_waiting=3)
    for k in range(10):                          # panoramas whose stamps never come
        assert pairs.add_waiting(k * 100 * MS, k) is None
    assert sorted(pairs.waiting.values()) == [7, 8, 9]
    assert abs(pairs.oldest_waiting_age_s() - 0.2) < 1e-12
    pairs.add_reference(3000 * MS, "late")       # 2 s on: everything before 2 s is gone
    assert not pairs.waiting and list(pairs.references) == [3000 * MS]
    assert pairs.add_waiting(50 * MS, "bag again") is None   # the clock went back: the old run is forgotten
    assert not pairs.references and list(pairs.waiting) == [50 * MS]


def test_each_direction_comes_from_the_camera_whose_axis_is_nearest():
    rig = load_rig(None, "cpu")
    axes = np.stack([c.axes()[2] for c in rig.cameras])
    assert camera_of_bearing(rig, axes).tolist() == list(range(len(rig.cameras)))
    yaw = np.arctan2(axes[:, 1], axes[:, 0])
    # just either side of the seam between cameras 0 and 1 (half-way between their axes)
    seam = yaw[0] + np.angle(np.exp(1j * (yaw[1] - yaw[0]))) / 2
    sides = [[np.cos(seam + d), np.sin(seam + d), -0.1] for d in (-0.01, 0.01)]
    assert sorted(camera_of_bearing(rig, np.array(sides)).tolist()) == [0, 1]
    assert camera_of_bearing(rig, np.zeros((0, 3))).shape == (0,)


def test_a_box_is_captured_when_its_cameras_saw_its_two_sides():
    rig = load_rig(None, "cpu")
    pano = rig.panorama
    stamps = np.array([100, 200, 300, 400]) * MS
    axes = np.stack([c.axes()[2] for c in rig.cameras])
    yaw = np.arctan2(axes[:, 1], axes[:, 0])
    v = pano.height_px / 2
    u_axis0 = float(pano.column(yaw[0]))
    seam01 = float(pano.column(yaw[0] + np.angle(np.exp(1j * (yaw[1] - yaw[0]))) / 2))
    inside = [u_axis0 - 5, v - 5, u_axis0 + 5, v + 5]                   # around camera 0's axis
    across = [min(seam01 - 6, seam01 + 6), v - 5, max(seam01 - 6, seam01 + 6), v + 5]   # on the 0/1 seam
    got = box_capture_stamps_ns(rig, np.array([inside, across]), stamps)
    assert got.tolist() == [100 * MS, 150 * MS]
    assert box_capture_stamps_ns(rig, np.zeros((0, 4)), stamps).shape == (0,)
    # how far apart its two sides were captured: nothing inside one camera, 100 ms across the seam
    across_ns, left_ns, right_ns = box_capture_gaps_ns(rig, np.array([inside, across]), stamps)
    assert across_ns.tolist() == [0, 100 * MS] and left_ns.tolist() == [0, 0] and right_ns.tolist() == [0, 0]
    # boxes ending 1 px before the seam, either side of it: the 2 px beyond lie in the other camera
    left_of_seam = [min(seam01 - 11, seam01 - 1), v - 5, max(seam01 - 11, seam01 - 1), v + 5]
    right_of_seam = [min(seam01 + 1, seam01 + 11), v - 5, max(seam01 + 1, seam01 + 11), v + 5]
    across_ns, left_ns, right_ns = box_capture_gaps_ns(rig, np.array([left_of_seam, right_of_seam]), stamps)
    assert across_ns.tolist() == [0, 0] and left_ns.tolist() == [0, 100 * MS] and right_ns.tolist() == [100 * MS, 0]
    assert box_capture_gaps_ns(rig, np.array([left_of_seam]), stamps, margin_px=0.5)[2].tolist() == [0]
    captures = CameraCaptures(rig, stamps)
    assert captures.box_stamps_ns(np.array([across])).tolist() == [150 * MS]
    assert captures.box_gaps_s(np.array([inside, across]))[0] == pytest.approx([0.0, 0.1])
    assert box_capture_gaps_ns(rig, np.array([across]), np.full(4, 7 * MS))[0].tolist() == [0]   # triggered
    # where the seams are does not depend on the stamps
    seams = CameraCaptures(rig, np.zeros(4, np.int64)).box_seams(np.array([inside, across, left_of_seam, right_of_seam]))
    assert [x.tolist() for x in seams] == [[False, True, False, False], [False, False, False, True],
                                           [False, False, True, False]]
