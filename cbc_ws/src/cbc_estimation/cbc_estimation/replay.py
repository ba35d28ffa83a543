"""A recorded bag's detections replayed through the estimator, scored against its ground truth.

`cbc plkf replay` (noise_cli) answers, for the robots' own recorded run: how far off are the
estimates, and is the filter's covariance right (NEES), with the settings of a ROS 2
parameters file such as config/launch/estimator.yaml, or that file and a fitted one from
`cbc plkf fit-noise` on top.  Each observer's frames (labelled_errors.bag_frames) become the
episode steps of `cbc bench plkf`, with the observer's own odometry from the bag, and run
through its run_filters: the same tracker, the same error and NEES figures, the bearing-only
KF and raw triangulation beside it.  Every track is scored, also the tentative ones that the
node does not publish yet (min_hits).

Parameters files are read as ROS 2 reads them for one node: the `ros__parameters` of every
node-name key (`/**`, `estimator`, `/robot_1/estimator`, ...) in file order, later values
winning.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from cbc_sim.errors import ConfigError, read_parameters_file

from .bench import Observation, Step, simulate
from .imm import DEFAULT_MODES, IMMParams
from .labelled_errors import LabelledErrors, bag_frames
from .plkf import PLKFParams
from .tracks import DEFAULT_GATE_PROBABILITY

PLKF_FIELDS = {f.name: f.type for f in fields(PLKFParams)}
TRACKER_PARAMETERS = ("track_timeout_s", "gate_probability", "merge_distance_m")
IMM_PARAMETERS = ("motion_model", "imm_sigma_p2", "imm_sigma_v2", "imm_switch_rate_hz")
OUTPUT_ONLY = ("min_hits", "frame_id", "use_sim_time", "stats_period_s")   # no effect on the estimates


def read_parameter_files(paths: list) -> dict:
    """The merged ros__parameters of every node-name key of the YAML files, in order."""
    values = {}
    for path in map(Path, paths):
        for parameters in read_parameters_file(path).values():
            values.update(parameters)
    return values


@dataclass
class EstimatorSettings:
    """What estimator_node would run with: the PLKF, its IMM modes (None: one PLKF per track),
    the tracker's settings, and the parameters that were not used."""
    params: PLKFParams
    imm: IMMParams | None
    tracker_options: dict
    ignored: list


def number(name: str, value, where: str) -> float:
    """value as a float.  A string that reads as one counts: YAML 1.1 (PyYAML) reads an unquoted
    1e-06 as a string, ROS 2's parameter parser as a double."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: {name}", value, "a number")
    return float(value)


def estimator_settings(values: dict, where: str = "parameters") -> EstimatorSettings:
    """EstimatorSettings from estimator_node parameter values (the node's names and defaults);
    where names their source in errors (ConfigError, its parameter "WHERE: NAME")."""
    try:
        return _settings(values, where)
    except ConfigError as exc:
        if exc.parameter.startswith(f"{where}: "):
            raise
        raise ConfigError(f"{where}: {exc.parameter}", exc.value, exc.expected) from None


def _settings(values: dict, where: str) -> EstimatorSettings:
    plkf = {}
    for name, value in values.items():
        if name not in PLKF_FIELDS:
            continue
        if PLKF_FIELDS[name] in (bool, "bool"):
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: {name}", value, "true or false")
            plkf[name] = value
        else:
            plkf[name] = number(name, value, where)
    params = PLKFParams(**plkf).validate()
    model = values.get("motion_model", "plkf")
    if model not in ("plkf", "imm"):
        raise ConfigError(f"{where}: motion_model", model, "plkf | imm")
    imm = None
    if model == "imm":
        imm = IMMParams.from_lists(values.get("imm_sigma_p2", [m.sigma_p2 for m in DEFAULT_MODES]),
                                   values.get("imm_sigma_v2", [m.sigma_v2 for m in DEFAULT_MODES]),
                                   number("imm_switch_rate_hz",
                                          values.get("imm_switch_rate_hz", IMMParams().switch_rate_hz), where))
    tracker = {"timeout_s": number("track_timeout_s", values.get("track_timeout_s", 1.0), where),
               "gate_probability": number("gate_probability",
                                          values.get("gate_probability", DEFAULT_GATE_PROBABILITY), where),
               "merge_distance_m": number("merge_distance_m", values.get("merge_distance_m", params.diameter_m),
                                          where)}
    used = set(PLKF_FIELDS) | set(TRACKER_PARAMETERS) | set(IMM_PARAMETERS) | set(OUTPUT_ONLY)
    return EstimatorSettings(params, imm, tracker, sorted(set(values) - used))


def read_odometry(path: Path, observers: list) -> dict:
    """{robot id: (stamps ns [K], body velocity [K, 2] m/s, yaw rate [K] rad/s)} of each observer's
    /robot_<id>/odom; InputError naming the missing topics."""
    from cbc_sim.bag import open_bag, read_messages, require_topics
    from cbc_sim.ros_convert import stamp_to_ns
    topics = {rid: f"/robot_{rid}/odom" for rid in observers}
    reader = open_bag(path)
    try:
        require_topics(reader, path, {t: "nav_msgs/Odometry: the observer's own motion, which the tracker takes "
                                         "out" for t in topics.values()})
        rows = {rid: [] for rid in observers}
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


def bag_steps(path: Path | str, topic: str, diameter_m: float, center_dz_m: float, range_m: float,
              gate_widths: float, max_truth_gap_s: float, counts: LabelledErrors) -> list:
    """One list of bench Steps per observer of the bag: at each of its frames the truth of every
    robot, its own labelled detections and odometry (the latest message at or before the frame;
    none yet: standing still), every other robot observing nothing."""
    path = Path(path)
    truth, frames = bag_frames(path, topic, diameter_m, center_dz_m, range_m, gate_widths, max_truth_gap_s, counts)
    observers = sorted({f.observer for f in frames})
    odometry = read_odometry(path, [int(truth.ids[i]) for i in observers])
    n = len(truth.ids)
    nobody = Observation([], np.zeros(0, int))
    steps = {i: [] for i in observers}
    for f in frames:
        stamps, velocity, yaw_rate = odometry[int(truth.ids[f.observer])]
        k = int(np.searchsorted(stamps, f.t_ns, side="right")) - 1
        odom_cmd, rates = np.zeros((n, 2)), np.zeros(n)
        if k >= 0:
            odom_cmd[f.observer], rates[f.observer] = velocity[k], yaw_rate[k]
        observations = [nobody] * n
        observations[f.observer] = Observation(f.detections, f.visible)
        steps[f.observer].append(Step(f.t_ns * 1e-9, f.pos, f.yaw, f.vel, rates, odom_cmd, observations, truth.group))
    return [s for s in steps.values() if len(s) >= 2]


def bag_episodes(step_lists_by_bag: list) -> list:
    """(episode, steps) pairs for bench.simulate: the bag's index is the episode of each of its
    observers' step lists, so that the episode-clustered interval treats each bag as one."""
    return [(episode, steps) for episode, step_lists in enumerate(step_lists_by_bag) for steps in step_lists]


def replay(step_lists_by_bag: list, settings: EstimatorSettings, range_m: float, center_dz_m: float,
           baselines: bool = True) -> dict:
    """bench.simulate's figures of every observer's steps of every bag (bag_episodes), pooled;
    baselines: also the bearing-only KF and raw triangulation."""
    return simulate(settings.params, bag_episodes(step_lists_by_bag), range_m, baselines, settings.imm,
                    tracker_options=settings.tracker_options, center_dz_m=center_dz_m)
