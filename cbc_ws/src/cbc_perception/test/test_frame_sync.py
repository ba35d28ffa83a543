"""The stitcher's rule of when to make a panorama (cbc_perception.frame_sync.FrameSync)."""

from __future__ import annotations

from cbc_perception.frame_sync import FrameSync

MS = 1_000_000


def test_cameras_triggered_together_make_a_panorama_when_the_last_frame_of_a_stamp_is_in():
    sync = FrameSync(4, wait_s=0.05, max_frame_age_s=0.2)
    for stamp in (0, 33 * MS):
        assert [sync.add(k, stamp, now_s=0.0) for k in range(4)] == [None, None, None, stamp]
    assert sync.add(2, 33 * MS, now_s=0.0) is None          # one frame again: no second panorama
    # lockstep re-sends the step's frames (the chain lost its panorama): one panorama again
    assert [sync.add(k, 33 * MS, now_s=1.0) for k in (0, 1, 3)] == [None, None, 33 * MS]
    assert sync.add(2, 33 * MS, now_s=1.0) is None


def test_free_running_cameras_make_one_panorama_per_frame_period_with_the_newest_stamp():
    sync = FrameSync(4, wait_s=10.0, max_frame_age_s=0.2)   # the late path never fires here
    made = []
    for period in range(5):
        for k in range(4):                                   # four phases, 8 ms apart
            stamp = period * 33 * MS + k * 8 * MS
            got = sync.add(k, stamp, now_s=stamp / 1e9)
            if got is not None:
                made.append(got)
    assert made == [p * 33 * MS + 24 * MS for p in range(5)]
    # a camera that runs faster than the others makes no panorama on its own
    assert sync.add(0, 200 * MS, 0.2) is None and sync.add(0, 233 * MS, 0.233) is None


def test_lockstep_resending_free_running_frames_makes_their_panorama_again():
    """The simulator with camera_delays_s: a step's four frames have four stamps; sent again
    (the chain lost the panorama), they make it again, and only once all four are in."""
    sync = FrameSync(4, wait_s=10.0, max_frame_age_s=0.2)
    for period in range(3):
        stamps = [period * 33 * MS + k * 8 * MS for k in range(4)]
        assert [sync.add(k, s, 0.0) for k, s in enumerate(stamps)] == [None, None, None, stamps[-1]]
    assert [sync.add(k, s, 1.0) for k, s in enumerate(stamps)] == [None, None, None, stamps[-1]]
    assert [sync.add(k, s, 2.0) for k, s in enumerate(stamps[:3])] == [None, None, None]   # camera 3's is lost


def test_a_set_further_apart_than_a_frame_period_waits_for_the_camera_behind():
    """Camera 3's frames come in late (a slow link): its frame of period 2 arrives after the
    others' of period 4, 58 ms before the newest; the panorama waits for its next."""
    sync = FrameSync(4, wait_s=10.0, max_frame_age_s=0.2)
    stamps = {(p, k): p * 33 * MS + k * 8 * MS for p in range(5) for k in range(4)}
    made = [sync.add(k, stamps[p, k], 0.0) for p in range(2) for k in range(4)]
    assert made[-1] == stamps[1, 3] and sync.frame_period_ns() == 33 * MS
    # phases 0, 8, 16, 24 ms of 33: the tightest set spans 24 ms
    assert [sync.add(k, stamps[p, k], 0.0) for p in (2, 3, 4) for k in range(3)] == [None] * 9
    assert sync.add(3, stamps[2, 3], 0.0) is None             # every one newer, but 58 ms apart
    assert sync.add(3, stamps[3, 3], 0.0) == stamps[4, 2]     # 25 ms apart


def test_after_a_lost_frame_the_panoramas_return_to_the_cameras_phase_order():
    """5-Hz cameras 2 ms apart; camera 2's frame of period 7 is lost.  The first set complete
    after it holds camera 3's frame of period 7, 198 ms old: it waits for camera 3's of period
    8, and every later panorama again ends with camera 3 (not one period stale ever after)."""
    sync = FrameSync(4, wait_s=10.0, max_frame_age_s=0.25)
    made = []
    for period in range(12):
        for k in range(4):
            if (period, k) == (7, 2):
                continue
            got = sync.add(k, period * 200 * MS + k * 2 * MS, 0.0)
            if got is not None:
                made.append(got)
    assert made == [p * 200 * MS + 6 * MS for p in range(12) if p != 7]


def test_a_late_camera_waits_wait_s_then_its_last_frame_is_used_unless_too_old():
    sync = FrameSync(4, wait_s=0.05, max_frame_age_s=0.2)
    for k in range(4):
        sync.add(k, 0, now_s=0.0)
    for k in range(3):                                       # camera 3's next frame is lost
        assert sync.add(k, 33 * MS, now_s=1.0) is None
    assert sync.check_late(now_s=1.04) == (None, [])         # still waiting
    assert sync.check_late(now_s=1.06) == (33 * MS, [])      # its frame of 0 ms is 33 ms old: used
    for k in range(3):
        sync.add(k, 300 * MS, now_s=2.0)
    assert sync.check_late(now_s=2.06) == (None, [3])         # now 300 ms old: no panorama, camera 3 named
    assert sync.check_late(now_s=2.2) == (None, [])          # named once, until newer frames come
    assert [sync.add(k, 333 * MS, now_s=2.3) for k in range(4)] == [None, None, None, 333 * MS]


def test_a_clock_that_goes_back_starts_over():
    sync = FrameSync(2, wait_s=0.05, max_frame_age_s=0.2)
    assert [sync.add(k, 5_000 * MS, 0.0) for k in range(2)] == [None, 5_000 * MS]
    assert sync.add(0, 4_900 * MS, 0.1) is None               # 100 ms back, within the age: an old frame ...
    assert sync.add(1, 5_033 * MS, 0.1) is None               # ... that still keeps the next panorama waiting
    assert sync.add(0, 0, 1.0) is None                        # 5 s back: the bag played again from its start
    assert sync.add(1, 0, 1.0) == 0
