"""When the stitcher makes a panorama, and of which camera frames (ROS-free; stitcher_node's rule).

A panorama is made of each camera's latest frame and stamped with the newest of them:
  - at once, when every camera has a frame newer than the last panorama's stamp and the frames
    lie as close together as the cameras' phases allow (tight_enough): cameras triggered
    together (the simulator) when the last of one stamp's frames is in, free-running cameras
    once per frame period, when the camera that ends their phase cycle has its new frame.  A
    set further apart holds a frame from before a late or lost one, and waits for that
    camera's next (which would otherwise lock every later panorama onto the same stale
    frame order);
  - again, when every camera has sent the last panorama's frames once more, stamps and all (the
    simulator's lockstep re-sends a step's frames when the robot's chain did not answer:
    something after the stitcher lost them); one camera's frame arriving twice makes nothing;
  - otherwise `wait_s` (wall time) after the first newer frame came in, if no camera's latest
    frame is older than the newest by more than `max_frame_age_s`; if one is, no panorama, and
    the cameras that are behind are named.
Why not wait for four equal stamps (the rule until 2026-12-21): free-running cameras never give
them, so every panorama waited `wait_s`.  `cbc bench perception`'s frame-sync table (four 30-Hz
cameras at random phases, simulated arrivals, `wait_s` 0.05 s): 15.7 panoramas a second with
that rule, 30.0 with this one (frames of one panorama 19.0 and 18.2 ms apart on average); with
1 ms of stamp jitter and 2% of the frames lost, 15.7 and 28.2; with 10% lost, 15.6 and 23.4
(20 runs of 10 s each, 2026-12-21).  Free-running cameras' frames in one panorama are up to
one frame period apart, and the panorama carries the newest stamp: the columns of the older
frames show the scene as it was up to that much earlier.  stitcher_node therefore publishes
every frame's stamp (`panorama_stamps`), the detector stamps each detection with its camera's,
and the estimator turns each bearing by the robot's rotation since (cbc_estimation.tracks).
"""

from __future__ import annotations


class FrameSync:
    """The stitcher's rule above, for `n_cameras` cameras; stamps in ns, wall times in s."""

    def __init__(self, n_cameras: int, wait_s: float, max_frame_age_s: float) -> None:
        self.wait_s = float(wait_s)
        self.max_age_ns = int(round(float(max_frame_age_s) * 1e9))
        self.stamps_ns = [-1] * n_cameras
        self.intervals_ns = [0] * n_cameras      # each camera's time between its last two stamps
        self.arrived = [False] * n_cameras       # a frame came in since the last panorama
        self.published_ns = -1
        self.published_stamps_ns: list[int] = []  # each camera's stamp in the last panorama
        self.first_new_wall_s: float | None = None

    def add(self, camera: int, stamp_ns: int, now_s: float) -> int | None:
        """A frame of camera `camera` came in: the stamp of the panorama to make now, or None.
        A stamp more than `max_frame_age_s` before the last panorama's is a clock that went back
        (a bag played again, a simulation restarted): the frames before it are forgotten."""
        if stamp_ns < self.published_ns - self.max_age_ns:
            self.stamps_ns, self.intervals_ns = [-1] * len(self.stamps_ns), [0] * len(self.stamps_ns)
            self.published_ns, self.published_stamps_ns, self.first_new_wall_s = -1, [], None
        if self.stamps_ns[camera] >= 0 and stamp_ns > self.stamps_ns[camera]:
            self.intervals_ns[camera] = int(stamp_ns) - self.stamps_ns[camera]
        self.stamps_ns[camera] = int(stamp_ns)
        self.arrived[camera] = True
        if stamp_ns > self.published_ns and self.first_new_wall_s is None:
            self.first_new_wall_s = now_s
        return self._published(max(self.stamps_ns)) if self.complete() else None

    def complete(self) -> bool:
        """The latest frames make a panorama now: every one newer than the last panorama's, and
        tight_enough; or every camera sent its frame of the last panorama again."""
        if all(self.arrived) and self.stamps_ns == self.published_stamps_ns:
            return True
        return all(s > self.published_ns for s in self.stamps_ns) and self.tight_enough()

    def frame_period_ns(self) -> int | None:
        """The cameras' frame period as their stamps show it (median of each camera's last
        interval); None until every camera has sent two frames."""
        if not all(self.intervals_ns):
            return None
        ordered = sorted(self.intervals_ns)
        return ordered[len(ordered) // 2]

    def tight_enough(self) -> bool:
        """The latest frames lie within the shortest window the cameras' phases allow (one
        frame period less the largest gap between consecutive phases), plus a quarter period
        for jitter; before the period is known, within max_frame_age_s."""
        spread_ns = max(self.stamps_ns) - min(self.stamps_ns)
        period_ns = self.frame_period_ns()
        if period_ns is None:
            return spread_ns <= self.max_age_ns
        phases = sorted(s % period_ns for s in self.stamps_ns)
        gaps = [b - a for a, b in zip(phases, phases[1:])] + [phases[0] + period_ns - phases[-1]]
        return spread_ns <= period_ns - max(gaps) + period_ns // 4

    def check_late(self, now_s: float) -> tuple[int | None, list[int]]:
        """(stamp of the panorama to make now or None, the cameras too far behind to make one):
        called periodically, for a camera whose frame is late or lost."""
        if self.first_new_wall_s is None or now_s - self.first_new_wall_s < self.wait_s:
            return None, []
        newest = max(self.stamps_ns)
        behind = [k for k, s in enumerate(self.stamps_ns) if s < 0 or newest - s > self.max_age_ns]
        if behind:
            self._published(newest)        # waits for frames newer than these, as after a panorama
            return None, behind
        return self._published(newest), []

    def _published(self, stamp_ns: int) -> int:
        self.published_ns = stamp_ns
        self.published_stamps_ns = list(self.stamps_ns)
        self.first_new_wall_s = None
        self.arrived = [False] * len(self.arrived)
        return stamp_ns
