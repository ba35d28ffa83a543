"""Track management: one PLKF per tracked neighbour (or one IMM of PLKFs, cbc_estimation.imm).

Per frame of selected detections (stamp t):
  1. every detection is checked (plkf.check_measurement, and a capture age between 0 and
     `timeout_s`); bad ones are rejected and counted, and touch no filter.  A detection
     captured `capture_age_s` before t (free-running cameras: its camera's frame is older than
     the panorama's newest) has its bearing turned by the observer's rotation since then
     (odometry's yaw rate times the age), so that it is a bearing in the body frame at t: at
     1.5 rad/s and one 30-Hz frame period that is 50 mrad, 17 times the detector's azimuth
     noise.  What the neighbour and the observer moved in that time is in the measurement
     model (z = p - age v, plkf.observation_matrix), in the gate and the update both (up to
     13 mm at the robots' 0.2 m/s each).  A track born of such a detection starts where the
     neighbour was at its capture (its velocity is unknown then);
  2. a frame older than the previous one is rejected whole;
  3. tracks not updated for longer than `timeout_s` are deleted (so no filter is
     predicted across a gap longer than the timeout);
  4. every track is predicted to t, with the observer's own motion since the last
     frame (odometry) taken out;
  5. detections are associated to tracks by optimal assignment (Hungarian, scipy) on
     the squared Mahalanobis distance of the pseudo-measurement, gated at the
     chi-square(3) quantile `gate_probability` (default 0.9999: a true detection outside
     the gate is a gate miss, step 6, and at 0.99 that happened to one detection in a
     hundred, every 3 s for a neighbour seen at 30 Hz; the field angle's range error is
     skewed towards far readings, so its tail is heavier than the Gaussian's);
  6. matched tracks are updated and unmatched tracks coast on their prediction.  An
     unmatched detection whose pseudo-measurement lies within `merge_distance_m` of a track
     belongs to that track's robot.  If the track was measured this frame, the detection is
     a second box on the same robot and is dropped.  If the track coasts, the detection
     outside its gate (a gate miss: the track's prediction or the detection is off) updates
     it all the same, so that the robot keeps its track and id; before this rule the
     detection started a new track, which replaced the converged one at the next step.  The
     pseudo-linear update of a detection whose bearing is far off the track's can move the
     estimate away from both (R's long, range axis lies along the detection's bearing, and
     the two bearings meet only at the observer); then the track restarts at the detection
     and keeps its id.  Both kinds are counted (`association`).  On `cbc bench plkf`'s
     held-out detector episodes (seeds 10-13, the considered-bias IMM) this cut the tracks
     started from 500 to 329 and the velocity error from 0.030 to 0.028 m/s; the paper's
     PLKF had no gate miss there.  Any other unmatched detection starts a new track (a new
     id, never reused);
  7. tracks whose positions are closer than `merge_distance_m` (default: the neighbours'
     diameter `PLKFParams.diameter_m`, the closest two robots' centres can be) follow the
     same robot: the one
     measured this frame is kept over a coasting one, then the one with more measurements
     (stable ids); the other is deleted.  Without this, a neighbour that the attention
     drops for a few frames came back as a second track while the first still coasted,
     and a robot the detector split into two boxes got two tracks: in the closed loop
     (true-graph attention, 3 episodes) 54% of the published neighbour sets held a
     robot twice, which the policy never saw in training.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .imm import IMMPLKF, IMMParams
from .plkf import (PLKF, MeasurementError, PLKFParams, bearing_at_frame, check_measurement, pseudo_measurement,
                   vector_length)

DEFAULT_GATE_PROBABILITY = 0.9999


@dataclass
class Detection:
    bearing: np.ndarray          # unit vector, body frame at its capture time
    field_angle_rad: float
    attention: float = 1.0
    capture_age_s: float = 0.0   # how long before its frame's stamp its camera frame was captured


@dataclass
class _Measurement:
    """A checked detection of the current frame: its bearing turned to the body frame at the
    frame's stamp (bearing_at_frame), captured capture_age_s before that stamp."""
    bearing: np.ndarray
    field_angle_rad: float
    attention: float
    capture_age_s: float


@dataclass
class Track:
    track_id: int
    filter: PLKF | IMMPLKF
    last_update_s: float
    attention: float
    hits: int = 1
    born_s: float = 0.0
    detection_index: int = -1     # index of the detection it took in the last frame (-1: coasting)


@dataclass
class AssociationCounts:
    """Step 6 of the module docstring: detections that their own robot's track did not gate."""
    gate_misses: int = 0      # folded into the coasting track of their robot
    restarts: int = 0         # of those, the ones its track restarted at (same id)
    second_boxes: int = 0     # dropped: their robot's track took another box this frame


@dataclass
class Rejections:
    bad_measurement: int = 0
    stale_frame: int = 0
    reasons: list = field(default_factory=list)

    @property
    def total(self) -> int:
        return self.bad_measurement + self.stale_frame


class Tracker:
    def __init__(self, params: PLKFParams | None = None, timeout_s: float = 1.0,
                 gate_probability: float = DEFAULT_GATE_PROBABILITY,
                 merge_distance_m: float | None = None, imm: IMMParams | None = None,
                 capture_stamps: bool = True) -> None:
        """imm: None for one PLKF per track (the paper's filter), else an IMM of its motion modes;
        capture_stamps False: every detection's capture_age_s is taken as 0 (step 1)."""
        self.params = (params or PLKFParams()).validate()
        self.imm = None if imm is None else imm.validate()
        self.timeout_s = timeout_s
        self.capture_stamps = bool(capture_stamps)
        # None: one neighbour diameter; 0 disables merging.
        self.merge_distance_m = self.params.diameter_m if merge_distance_m is None else merge_distance_m
        self.gate = float(chi2.ppf(gate_probability, 3))
        self.tracks: list[Track] = []
        self.next_id = 0
        self.last_t = None
        self.rejections = Rejections()
        self.association = AssociationCounts()
        self._own_velocity = np.zeros(3)
        self._own_omega = 0.0
        self._last_own_velocity = None

    def set_odometry(self, velocity_body: np.ndarray, omega_radps: float) -> None:
        """The observer's latest velocity (m/s, body frame) and yaw rate (rad/s)."""
        v = np.zeros(3)
        v[:len(velocity_body)] = velocity_body
        if not (np.isfinite(v).all() and np.isfinite(omega_radps)):
            self._reject("bad_measurement", "odometry with NaN or inf")
            return
        self._own_velocity, self._own_omega = v, float(omega_radps)

    def _reject(self, kind: str, reason: str) -> None:
        setattr(self.rejections, kind, getattr(self.rejections, kind) + 1)
        self.rejections.reasons.append(reason)
        del self.rejections.reasons[:-20]

    def step(self, t_s: float, detections: list[Detection]) -> list[Track]:
        """Process one frame at time t_s; returns the live tracks."""
        if not np.isfinite(t_s):
            self._reject("stale_frame", "frame stamp is not finite")
            return self.tracks
        if self.last_t is not None and t_s < self.last_t:
            self._reject("stale_frame", f"frame stamp {t_s:.3f} s is older than the last one ({self.last_t:.3f} s)")
            return self.tracks
        good = []
        for index, d in enumerate(detections):
            try:
                bearing = check_measurement(d.bearing, d.field_angle_rad)
                age_s = float(d.capture_age_s) if self.capture_stamps else 0.0
                if not 0.0 <= age_s <= self.timeout_s:
                    raise MeasurementError(f"capture age {age_s:.4g} s: expected 0 .. the track timeout "
                                           f"({self.timeout_s:g} s) before its frame's stamp")
            except MeasurementError as exc:
                self._reject("bad_measurement", str(exc))
                continue
            good.append((index, _Measurement(bearing_at_frame(bearing, age_s, self._own_omega),
                                             float(d.field_angle_rad), float(d.attention), age_s)))
        self.tracks = [tr for tr in self.tracks if t_s - tr.last_update_s <= self.timeout_s]
        dt = 0.0 if self.last_t is None else t_s - self.last_t
        if self.last_t is not None and dt > 0:
            for tr in self.tracks:
                tr.filter.predict(dt, self._own_omega * dt, self._last_own_velocity, self._own_velocity)
        self._last_own_velocity = self._own_velocity.copy()
        self.last_t = t_s
        matches, unmatched = self._associate([d for _, d in good])
        for tr in self.tracks:
            tr.detection_index = -1
        for ti, di in matches:
            self._take(self.tracks[ti], *good[di], t_s)
        for di in unmatched:
            index, d = good[di]
            owner, z = self._track_near(d)
            if owner is None:
                self.tracks.append(Track(self.next_id, self._new_filter(d), t_s, d.attention, born_s=t_s,
                                         detection_index=index))
                self.next_id += 1
            elif owner.detection_index < 0:
                self._take_gate_miss(owner, index, d, z, t_s)
            else:
                self.association.second_boxes += 1
        self._merge_duplicates()
        return self.tracks

    def _take(self, tr: Track, index: int, d: _Measurement, t_s: float) -> None:
        """Update track tr with detection d (number `index` of the frame at t_s)."""
        tr.filter.update(d.bearing, d.field_angle_rad, d.capture_age_s)
        tr.last_update_s, tr.attention, tr.hits, tr.detection_index = t_s, d.attention, tr.hits + 1, index

    def _take_gate_miss(self, tr: Track, index: int, d: _Measurement, z: np.ndarray, t_s: float) -> None:
        """Step 6: detection d (pseudo-measurement z, m) fell outside the gate of its robot's
        coasting track tr."""
        self.association.gate_misses += 1
        miss_m = vector_length(tr.filter.position - z)
        self._take(tr, index, d, t_s)
        if vector_length(tr.filter.position - z) > miss_m:
            tr.filter, tr.born_s = self._new_filter(d), t_s
            self.association.restarts += 1

    def _track_near(self, d: _Measurement) -> tuple[Track | None, np.ndarray]:
        """(the track nearest to d's pseudo-measurement if closer than merge_distance_m, else
        None; the pseudo-measurement, m)."""
        z = pseudo_measurement(d.bearing, d.field_angle_rad, self.params.diameter_m)
        if self.merge_distance_m <= 0 or not self.tracks:
            return None, z
        distance_m = [vector_length(tr.filter.position - z) for tr in self.tracks]
        nearest = int(np.argmin(distance_m))
        return (self.tracks[nearest] if distance_m[nearest] < self.merge_distance_m else None), z

    def _new_filter(self, d: _Measurement) -> PLKF | IMMPLKF:
        if self.imm is None:
            return PLKF(d.bearing, d.field_angle_rad, self.params)
        return IMMPLKF(d.bearing, d.field_angle_rad, self.params, self.imm)

    def _merge_duplicates(self) -> None:
        """Step 7 of the module docstring: one track per robot."""
        if self.merge_distance_m <= 0 or len(self.tracks) < 2:
            return
        kept = []
        for tr in sorted(self.tracks, key=lambda t: (t.detection_index < 0, -t.hits, t.track_id)):
            if all(vector_length(tr.filter.position - k.filter.position) >= self.merge_distance_m for k in kept):
                kept.append(tr)
        keep_ids = {tr.track_id for tr in kept}
        self.tracks = [tr for tr in self.tracks if tr.track_id in keep_ids]

    def _associate(self, dets: list[_Measurement]) -> tuple[list, list]:
        if not dets:
            return [], []
        if not self.tracks:
            return [], list(range(len(dets)))
        big = 1e9
        cost = np.full((len(self.tracks), len(dets)), big)
        for i, tr in enumerate(self.tracks):
            for j, d in enumerate(dets):
                z, R = tr.filter.measurement_model(d.bearing, d.field_angle_rad)
                y, S = tr.filter.innovation(z, R, d.capture_age_s)
                m2 = float(y @ np.linalg.solve(S, y))
                if m2 <= self.gate:
                    cost[i, j] = m2
        rows, cols = linear_sum_assignment(cost)
        matches = [(r, c) for r, c in zip(rows, cols) if cost[r, c] < big]
        matched = {c for _, c in matches}
        return matches, [j for j in range(len(dets)) if j not in matched]
