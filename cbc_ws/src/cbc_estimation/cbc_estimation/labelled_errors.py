"""A robot's detections labelled with the robot each one measures, and their angle errors.

What the PLKF's measurement model (R, and the bias states) should assume is a property of
the camera and the detector, so it is measured on the robot's own detections against ground
truth (the simulator's, or a motion-capture system's `/swarm/ground_truth`), then fitted by
cbc_estimation.noise_fit.  This module does the labelling; `cbc plkf fit-noise` (noise_cli)
runs it on a recorded bag.

Labelling: at a frame's stamp, the truth (its message of that stamp, or linear between the
two around it when they are close: a robot's motion must be smooth between them) places
every other robot in the observer's body frame, relative to the camera centre, at the robot's
mid-height.  The candidates are the robots the observer can see, the ones not hidden behind a
nearer robot (cbc_sim.graphs.vision_graph, robots as discs of `diameter_m`); only those within
`range_m` (horizontal distance) have their errors kept.  Each detection goes to one candidate
by an optimal gated assignment (Hungarian: the most pairs within the gate, and of those the
smallest total angle between measured and true bearing); the gate is the candidate's own
angular half-width asin((l / 2) / d) times `gate_widths`.  A detection that does not lie on
a robot is a false box, not a large error of that robot, and would make R describe the
detector's mistakes rather than its noise.

A detection captured before its frame's stamp (free-running cameras: its own header stamp,
cbc_sim.ros_convert.capture_age_s) is labelled with its bearing turned to the frame's stamp by
the observer's rotation since (plkf.bearing_at_frame, the odometry's yaw rate at the frame), as
the tracker takes it; such a bag needs the observers' /robot_<i>/odom.  Its errors are measured
against the truth at its capture, in the observer's body frame then: what the camera and the
detector get wrong, not the odometry or the motion during the age, which the tracker models
(tracks.py step 1).

Errors are measured minus true, in rad: azimuth, elevation (of the unit bearing) and the
field angle, keyed (episode, observer, neighbour, frame) as noise_fit expects, where frame
counts the observer's detection messages, so consecutive frames of one pair are consecutive
keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from cbc_sim.errors import InputError
from cbc_sim.graphs import vision_graph
from cbc_sim.kinematics import rotate, wrap_angle
from cbc_sim.truth import GROUND_TRUTH, TruthSeries, read_truth

from .plkf import MeasurementError, bearing_at_frame, check_measurement
from .synthetic import true_field_angle


def angle_errors(bearing: np.ndarray, field_angle_rad: float, rel_true: np.ndarray,
                 diameter_m: float) -> tuple[float, float, float]:
    """(azimuth, elevation, field angle) errors in rad, measured minus true, of one detection
    (unit bearing [3], field angle) of a robot at body-frame position rel_true [3] (camera to
    its centre, m)."""
    g = np.asarray(bearing, float)
    p = np.asarray(rel_true, float)
    true_bearing = p / np.linalg.norm(p)
    return (float(wrap_angle(np.arctan2(g[1], g[0]) - np.arctan2(p[1], p[0]))),
            float(np.arcsin(np.clip(g[2], -1.0, 1.0)) - np.arcsin(true_bearing[2])),
            float(field_angle_rad - true_field_angle(p, diameter_m)))


def body_position(pos: np.ndarray, yaw: np.ndarray, i: int, j: int, center_dz_m: float) -> np.ndarray:
    """Robot j's position [3] m in robot i's body frame, camera to j's centre (center_dz_m: the
    centre's height above the camera), from world poses pos [N, 2], yaw [N]."""
    return np.r_[rotate(pos[j] - pos[i], -yaw[i]), center_dz_m]


def match_to_truth(bearings: np.ndarray, rel_true: np.ndarray, diameter_m: float,
                   gate_widths: float = 1.0) -> list[tuple[int, int, float]]:
    """(detection k, candidate m, angle rad) triples: the optimal assignment of unit bearings [K, 3] to the
    candidates at body-frame positions rel_true [M, 3] by the angle between measured and true
    bearing, each pair kept only within gate_widths times the candidate's angular half-width."""
    bearings = np.asarray(bearings, float).reshape(-1, 3)
    rel_true = np.asarray(rel_true, float).reshape(-1, 3)
    if not len(bearings) or not len(rel_true):
        return []
    true_dirs = rel_true / np.linalg.norm(rel_true, axis=1, keepdims=True)
    angle = np.arccos(np.clip(bearings @ true_dirs.T, -1.0, 1.0))                     # [K, M]
    half_width = np.arcsin(np.clip(diameter_m / 2 / np.linalg.norm(rel_true, axis=1), 0.0, 1.0))
    inside = angle <= gate_widths * half_width[None, :]
    # pairs outside the gate cost more than any set of pairs inside it, so that a box on no
    # robot can never push a true detection off its robot to lower the sum of the angles
    rows, cols = linear_sum_assignment(np.where(inside, angle, np.pi * (len(bearings) + 1)))
    return [(int(k), int(m), float(angle[k, m])) for k, m in zip(rows, cols) if inside[k, m]]


@dataclass
class LabelledFrame:
    """One observer's detection frame beside the truth at its stamp.  Robots are indices into the
    truth's ids; detections are (unit bearing [3], field angle rad, robot or -1 for a box on no
    robot in sight), the bad measurements left out; rel_true {robot: its position in the
    observer's body frame, camera to centre [3] m} of the robots in sight; visible: the robots in
    sight within range_m; capture_ages_s: per detection, how long before t_ns its camera frame was
    captured; rel_at_capture {detection index: its robot's position in the observer's body frame
    at its capture [3] m} of the labelled detections with an age (the angle errors are measured
    against it); odometry: the observer's (body velocity [2] m/s, yaw rate rad/s) at the latest
    message at or before t_ns (zeros before the first), None where the bag has no odometry of
    the observer."""
    observer: int
    frame: int
    t_ns: int
    pos: np.ndarray
    yaw: np.ndarray
    vel: np.ndarray
    detections: list
    rel_true: dict
    visible: np.ndarray
    capture_ages_s: list = field(default_factory=list)
    rel_at_capture: dict = field(default_factory=dict)
    odometry: tuple | None = None


@dataclass
class LabelledErrors:
    """The labelled errors of one or more bags and what labelling them found (counts)."""
    errors: dict = field(default_factory=dict)      # (episode, observer id, neighbour id, frame) -> 3 errors rad
    bearing_angles_rad: list = field(default_factory=list)  # per labelled detection: measured to true bearing
    frame_periods_s: list = field(default_factory=list)     # between consecutive frames of one observer
    frames: int = 0                                 # detection messages read
    frames_without_truth: int = 0                   # no ground truth around their stamp: skipped
    detections: int = 0                             # in the frames with truth
    rejected: int = 0                               # of them, bad measurements (plkf.check_measurement)
    visible: int = 0                                # robots the observers could see within range_m then
    labelled: int = 0                               # good detections on a robot in sight within range_m
    unmatched: int = 0                              # good detections on no robot in sight (false boxes)
    beyond_range: int = 0                           # good detections on a robot farther than range_m
    observers: list = field(default_factory=list)   # robot ids whose detections were read

    @property
    def bearing_error_rms_rad(self) -> float:
        """The rms angle between measured and true bearing, rad (both axes; nan: no errors)."""
        return float(np.sqrt(np.mean(np.square(self.bearing_angles_rad)))) if self.bearing_angles_rad else float("nan")

    @property
    def frame_period_s(self) -> float:
        """The median time between consecutive frames of one observer, s (nan: fewer than 2 frames)."""
        return float(np.median(self.frame_periods_s)) if self.frame_periods_s else float("nan")

    def counts(self) -> dict:
        return {"frames": self.frames, "frames_without_truth": self.frames_without_truth,
                "detections": self.detections, "rejected": self.rejected, "labelled": self.labelled,
                "unmatched": self.unmatched, "beyond_range": self.beyond_range,
                "unmatched_share": self.unmatched / max(self.detections, 1), "visible": self.visible,
                "recall": self.labelled / max(self.visible, 1), "frame_period_s": self.frame_period_s,
                "observers": list(self.observers)}


def usable(bearing: np.ndarray, field_angle_rad: float) -> bool:
    """Whether the PLKF would take this measurement (plkf.check_measurement): a bad one measures
    no error."""
    try:
        check_measurement(bearing, field_angle_rad)
    except MeasurementError:
        return False
    return True


def read_odometry(path: Path, observers: list, required: bool = True) -> dict:
    """{robot id: (stamps ns [K], body velocity [K, 2] m/s, yaw rate [K] rad/s)} of each observer's
    /robot_<id>/odom; required: InputError naming the missing topics, else missing ones are left
    out."""
    from cbc_sim.bag import open_bag, read_messages, require_topics
    from cbc_sim.ros_convert import stamp_to_ns
    reader = open_bag(path)
    try:
        have = {c.topic for c in reader.connections}
        topics = {rid: f"/robot_{rid}/odom" for rid in observers if required or f"/robot_{rid}/odom" in have}
        require_topics(reader, path, {t: "nav_msgs/Odometry: the observer's own motion, which the tracker takes "
                                         "out" for t in topics.values()})
        if not topics:
            return {}               # (read_messages of no topic reads them all)
        rows = {rid: [] for rid in topics}
        by_topic = {t: rid for rid, t in topics.items()}
        for topic, _, msg in read_messages(reader, list(topics.values())):
            tw = msg.twist.twist
            rows[by_topic[topic]].append((stamp_to_ns(msg.header.stamp), tw.linear.x, tw.linear.y, tw.angular.z))
    finally:
        reader.close()
    out = {}
    for rid, r in rows.items():
        a = np.array(sorted(r), float).reshape(-1, 4)
        out[rid] = (a[:, 0].astype(np.int64), a[:, 1:3], a[:, 3])
    return out


def odometry_at(odometry: tuple, t_ns: int) -> tuple[np.ndarray, float] | None:
    """(body velocity [2] m/s, yaw rate rad/s) of read_odometry's series at the latest message at
    or before t_ns; None before the first."""
    stamps, velocity, yaw_rate = odometry
    k = int(np.searchsorted(stamps, t_ns, side="right")) - 1
    return None if k < 0 else (velocity[k], float(yaw_rate[k]))


def detection_topics(reader, topic: str) -> dict:
    """{robot id: topic} of every /robot_<id>/<topic> in the bag."""
    out = {}
    for c in reader.connections:
        parts = c.topic.strip("/").split("/")
        if len(parts) == 2 and parts[1] == topic and parts[0].startswith("robot_") and parts[0][6:].isdigit():
            out[int(parts[0][6:])] = c.topic
    return dict(sorted(out.items()))


def bag_frames(path: Path | str, topic: str, diameter_m: float, center_dz_m: float, range_m: float,
               gate_widths: float, max_truth_gap_s: float,
               counts: LabelledErrors) -> tuple[TruthSeries, list[LabelledFrame]]:
    """(truth, frames): the bag's /swarm/ground_truth and every /robot_<i>/<topic>
    (cbc_msgs/DetectionArray) frame labelled against it, as LabelledFrame in time order (frames
    without truth around their stamp are counted and skipped); what labelling finds is added to
    `counts`.  center_dz_m: the robots' centre height above the camera, m (negative: below)."""
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.ros_convert import detection_array_arrays, stamp_to_ns
    path = Path(path)
    reader = open_bag(path)
    try:
        truth = read_truth(reader, path)
        topics = detection_topics(reader, topic)
        if not topics:
            have = sorted(c.topic for c in reader.connections)
            raise InputError(path, f"/robot_<i>/{topic}", "no such detection topic (cbc_msgs/DetectionArray) "
                             f"in the bag (it has: {', '.join(have)})")
        index = {int(rid): n for n, rid in enumerate(truth.ids)}
        unknown = [rid for rid in topics if rid not in index]
        if unknown:
            raise InputError(path, GROUND_TRUTH, f"no ground truth of observer robot(s) {unknown}: its robot ids "
                             f"are {truth.ids.tolist()}")
        counts.observers = sorted(set(counts.observers) | set(topics))
        odometry = read_odometry(path, sorted(topics), required=False)
        frames = []
        mask = np.ones((1, len(truth.ids)), bool)
        frame_of = {rid: 0 for rid in topics}
        last_stamp = {}
        for tp, _, msg in read_messages(reader, list(topics.values())):
            rid = int(tp.strip("/").split("/")[0][6:])
            frame = frame_of[rid]
            frame_of[rid] += 1
            counts.frames += 1
            t_ns = stamp_to_ns(msg.header.stamp)
            if rid in last_stamp:
                counts.frame_periods_s.append((t_ns - last_stamp[rid]) * 1e-9)
            last_stamp[rid] = t_ns
            state = truth.at(t_ns, max_truth_gap_s)
            if state is None:
                counts.frames_without_truth += 1
                continue
            pos, yaw, vel = state
            dets = detection_array_arrays(msg)
            kept = [k for k, (g, th) in enumerate(zip(dets["bearings"], dets["field_angles"])) if usable(g, th)]
            good = [(dets["bearings"][k] / np.linalg.norm(dets["bearings"][k]), float(dets["field_angles"][k]))
                    for k in kept]
            ages_s = [float(dets["capture_ages_s"][k]) for k in kept]
            own = None
            if rid in odometry:
                own = odometry_at(odometry[rid], t_ns) or (np.zeros(2), 0.0)      # none yet: standing still
            elif any(ages_s):
                raise InputError(path, f"/robot_{rid}/odom", "nav_msgs/Odometry: its detections were captured "
                                 "before their frames' stamps (free-running cameras), and the observer's yaw "
                                 "rate turns their bearings to those stamps")
            yaw_rate = 0.0 if own is None else own[1]
            at_frame = [(bearing_at_frame(g, a, yaw_rate), th) for (g, th), a in zip(good, ages_s)]
            counts.detections += len(dets["field_angles"])
            counts.rejected += len(dets["field_angles"]) - len(good)
            i = index[rid]
            # every robot in sight is a candidate, so that a box on a robot beyond range_m is
            # counted as such, not as a false box
            seen = np.nonzero(vision_graph(pos[None], mask, np.inf, diameter_m)[0][i])[0]
            rel = np.array([body_position(pos, yaw, i, j, center_dz_m) for j in seen]).reshape(-1, 3)
            near = np.linalg.norm(rel[:, :2], axis=1) <= range_m
            counts.visible += int(near.sum())
            matches = match_to_truth(np.array([g for g, _ in at_frame]), rel, diameter_m, gate_widths)
            counts.unmatched += len(good) - len(matches)
            counts.beyond_range += sum(not near[m] for _, m, _ in matches)
            robot_of = {k: int(seen[m]) for k, m, _ in matches}
            for k, m, angle in matches:
                if near[m]:
                    counts.labelled += 1
                    counts.bearing_angles_rad.append(angle)
            rel_at_capture = {}
            for k, j in robot_of.items():
                then = truth.at(t_ns - int(round(ages_s[k] * 1e9)), max_truth_gap_s) if ages_s[k] else None
                if then is not None:
                    rel_at_capture[k] = body_position(then[0], then[1], i, j, center_dz_m)
            frames.append(LabelledFrame(i, frame, t_ns, pos, yaw, vel,
                                        [(g, th, robot_of.get(k, -1)) for k, (g, th) in enumerate(good)],
                                        {int(j): rel[m] for m, j in enumerate(seen)}, seen[near], ages_s,
                                        rel_at_capture, own))
    finally:
        reader.close()
    return truth, frames


def bag_errors(path: Path | str, topic: str = "detections", diameter_m: float = 0.3, center_dz_m: float = -0.075,
               range_m: float = 3.0, gate_widths: float = 1.0, max_truth_gap_s: float = 0.05,
               episode: int = 0, into: LabelledErrors | None = None) -> LabelledErrors:
    """The labelled errors of every frame of bag_frames (robots within range_m only) in `into` (a
    new LabelledErrors by default) under `episode`, keyed by robot id."""
    out = into if into is not None else LabelledErrors()
    truth, frames = bag_frames(path, topic, diameter_m, center_dz_m, range_m, gate_widths, max_truth_gap_s, out)
    return frame_errors(truth, frames, diameter_m, episode, out)


def frame_errors(truth: TruthSeries, frames: list[LabelledFrame], diameter_m: float, episode: int,
                 into: LabelledErrors) -> LabelledErrors:
    """The angle errors of bag_frames' labelled detections of robots within range, added to
    `into`.errors under (episode, observer id, robot id, frame); returns `into`.  A detection
    with a capture age is measured against its robot at its capture (a truth gap then: left
    out)."""
    ids = truth.ids
    for frame in frames:
        visible = set(frame.visible.tolist())
        ages_s = frame.capture_ages_s or [0.0] * len(frame.detections)
        for k, ((g, th, j), age_s) in enumerate(zip(frame.detections, ages_s)):
            rel = frame.rel_at_capture.get(k) if age_s else frame.rel_true.get(j)
            if j in visible and rel is not None:
                key = (episode, int(ids[frame.observer]), int(ids[j]), frame.frame)
                into.errors[key] = angle_errors(g, th, rel, diameter_m)
    return into
