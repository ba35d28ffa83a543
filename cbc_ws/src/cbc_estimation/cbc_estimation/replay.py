"""A recorded bag's detections replayed through the estimator, scored against its ground truth.

`cbc plkf replay` (noise_cli) answers, for the robots' own recorded run: how far off are the
estimates, and is the filter's covariance right (NEES), with the settings of a ROS 2
parameters file such as config/launch/estimator.yaml, or that file and a fitted one from
`cbc plkf fit-noise` on top.  Each observer's frames (labelled_errors.bag_frames) become the
episode steps of `cbc bench plkf`, with the observer's own odometry from the bag, and run
through its run_filters: the same tracker, the same error and NEES figures, the bearing-only
KF and raw triangulation beside it.  The tracks scored are those the node publishes: with at
least min_hits measurements.  The settings come from cbc_estimation.estimator_parameters,
the node's own table.

Parameters files are read as ROS 2 reads them for one node: the `ros__parameters` of every
node-name key (`/**`, `estimator`, `/robot_1/estimator`, ...) in file order, later values
winning.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbc_sim.errors import InputError, read_parameters_file

from .bench import Observation, Step, simulate
from .estimator_parameters import EstimatorSettings
from .labelled_errors import LabelledErrors, LabelledFrame, TruthSeries, bag_frames


def read_parameter_files(paths: list) -> dict:
    """The merged ros__parameters of every node-name key of the YAML files, in order."""
    values = {}
    for path in map(Path, paths):
        for parameters in read_parameters_file(path).values():
            values.update(parameters)
    return values


def bag_steps(path: Path | str, topic: str, diameter_m: float, center_dz_m: float, range_m: float,
              gate_widths: float, max_truth_gap_s: float, counts: LabelledErrors) -> list:
    """frame_steps of the bag's labelled frames (labelled_errors.bag_frames)."""
    truth, frames = bag_frames(path, topic, diameter_m, center_dz_m, range_m, gate_widths, max_truth_gap_s, counts)
    return frame_steps(path, truth, frames)


def frame_steps(path: Path | str, truth: TruthSeries, frames: list[LabelledFrame]) -> list:
    """One list of bench Steps per observer of the bag at `path`: at each of its labelled frames
    the truth of every robot, its own labelled detections and odometry (LabelledFrame.odometry:
    the latest message at or before the frame; none yet: standing still), every other robot
    observing nothing.  An observer without odometry in the bag is refused by its topic."""
    n = len(truth.ids)
    nobody = Observation([], np.zeros(0, int))
    steps = {}
    for f in frames:
        if f.odometry is None:
            rid = int(truth.ids[f.observer])
            raise InputError(path, f"/robot_{rid}/odom", "no such topic in the bag: expected nav_msgs/Odometry, "
                             "the observer's own motion, which the tracker takes out")
        odom_cmd, rates = np.zeros((n, 2)), np.zeros(n)
        odom_cmd[f.observer], rates[f.observer] = f.odometry
        observations = [nobody] * n
        observations[f.observer] = Observation(f.detections, f.visible, f.capture_ages_s)
        steps.setdefault(f.observer, []).append(Step(f.t_ns * 1e-9, f.pos, f.yaw, f.vel, rates, odom_cmd,
                                                     observations, truth.group))
    return [steps[i] for i in sorted(steps) if len(steps[i]) >= 2]


def bag_episodes(step_lists_by_bag: list) -> list:
    """(episode, steps) pairs for bench.simulate: the bag's index is the episode of each of its
    observers' step lists, so that the episode-clustered interval treats each bag as one."""
    return [(episode, steps) for episode, step_lists in enumerate(step_lists_by_bag) for steps in step_lists]


def replay(step_lists_by_bag: list, settings: EstimatorSettings, range_m: float, center_dz_m: float,
           baselines: bool = True) -> dict:
    """bench.simulate's figures of every observer's steps of every bag (bag_episodes), pooled;
    baselines: also the bearing-only KF and raw triangulation."""
    return simulate(settings.params, bag_episodes(step_lists_by_bag), range_m, baselines, settings.imm,
                    **replay_options(settings, center_dz_m))


def replay_options(settings: EstimatorSettings, center_dz_m: float) -> dict:
    """bench.run_filters' options that make it run and score as estimator_node would."""
    return {"tracker_options": settings.tracker_options, "min_hits": settings.min_hits, "center_dz_m": center_dz_m}
