"""`cbc plkf`: the estimator on a robot's own recorded detections, against ground truth.

    cbc launch --mode cloned --duration 60 --record run_bag \
        --record-topics '/swarm/ground_truth,/robot_*/detections,/robot_*/odom'
    cbc plkf fit-noise --bag run_bag --tune-switch-rate
    cbc plkf replay --bag other_run_bag --filter config=config/launch/estimator.yaml \
        --filter fitted=config/launch/estimator.yaml,results/noise_fit/estimator_bias_considered_imm.yaml
    ros2 run cbc_estimation estimator_node --ros-args --params-file config/launch/estimator.yaml \
        --params-file results/noise_fit/estimator_bias_considered_imm.yaml

Both read /swarm/ground_truth (cbc_msgs/SwarmState: the simulator's, or a motion-capture
system's) and one or more robots' /robot_<i>/<topic> (cbc_msgs/DetectionArray; `detections`,
the detector's every box, by default); each detection is labelled with the robot it lies on
(cbc_estimation.labelled_errors).

fit-noise fits the azimuth, elevation and field-angle errors by cbc_estimation.noise_fit, as
`cbc bench plkf` fits the detector on rendered frames:
  white              R's two levels from the errors' spread (the paper's model, fitted)
  frame_correlated   R from the errors' long-run variance (their frame-to-frame correlation)
  bias_considered    bias states for the errors' slowly varying part, as consider states
                     (Schmidt-Kalman), R for the rest: the measurement model of the bench's
                     most consistent rows
Each set is written as a ROS 2 parameters file holding only the measurement-model parameters,
to be given after the estimator's own file, beside noise_fit.md / noise_fit.json (every
figure, the counts, the machine).  --tune-switch-rate adds bias_considered_imm: that model in
the IMM (cbc_estimation.imm) with its switch rate bisected for a planar NEES of 4 by
replaying the bags (the bench's tune_switch_rate; the bags need /robot_<i>/odom), starting
from --estimator-params.  The bench's variance-scale step is not done here.

replay runs each --filter (estimator_node parameters files, later ones winning) over the
bags' frames with the observers' odometry (/robot_<i>/odom) and scores it against the truth
(cbc_estimation.replay): position and velocity errors, NEES with its band and track- and
bag-clustered intervals, per axis, beside the bearing-only KF and raw triangulation, into
results/plkf_replay/.  Replay a fitted file on other bags than it was fitted on: on its own
bag it is scored in-sample.
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.errors import ConfigError, InputError, require_range
from cbc_sim.params import SimParams
from cbc_sim.results import results_dir, write_results

from .bench import AXIS_TABLE_COLUMNS, CONSISTENCY_TABLE_COLUMNS, ERROR_TABLE_COLUMNS, source_figures
from .consistency import bisection_end, bisection_end_note
from .estimator_parameters import estimator_settings
from .labelled_errors import LabelledErrors, bag_frames, frame_errors
from .noise_fit import (ANGLES, LONG_RUN_WINDOW_S, bias_model_r, error_figures, frame_correlated_r, has_bias_fit,
                        white_r)
from .imm import IMMParams
from .parallel import add_jobs_option, with_jobs
from .plkf import PLKFParams
from .replay import bag_episodes, bag_steps, frame_steps, read_parameter_files, replay, replay_options

DEFAULT_ESTIMATOR_FILE = Path(os.environ.get("CBC_ROOT", ".")) / "config" / "launch" / "estimator.yaml"
MIN_LABELLED = 30               # detections below which no fit is made
MEASUREMENT_PARAMETERS = ("sigma_mu2", "sigma_el2", "sigma_omega2", "bias_sigma_mu2", "bias_sigma_el2",
                          "bias_sigma_omega2", "bias_time_s", "bias_consider")


def fit_measurement_model(labelled: LabelledErrors, base: PLKFParams) -> tuple[dict, dict]:
    """(figures, {model name: PLKFParams}) fitted to labelled errors; base gives everything else
    (Q, the diameter).  bias_considered is left out when the errors hold too few frames of one
    pair for the bias fit."""
    dt = labelled.frame_period_s
    window = max(int(round(LONG_RUN_WINDOW_S / dt)), 1)
    fit = error_figures(labelled.errors, dt, window)
    fit["bearing_error_rms_rad"] = labelled.bearing_error_rms_rad
    fit["long_run_window_frames"] = window
    models = {"white": white_r(base, fit), "frame_correlated": frame_correlated_r(base, fit)}
    if has_bias_fit(fit):
        models["bias_considered"] = replace(bias_model_r(base, fit), bias_consider=True).validate()
    return fit, models


def params_yaml(params: PLKFParams, comment: str, motion: dict | None = None) -> str:
    """A ROS 2 parameters file (any node name) with the measurement-model parameters of params,
    and motion's ({"motion_model": "imm", "imm_switch_rate_hz": rate}) when given."""
    lines = [f"# {line}" if line else "#" for line in comment.splitlines()]
    lines += ["/**:", "  ros__parameters:"]
    values = {name: getattr(params, name) for name in MEASUREMENT_PARAMETERS} | (motion or {})
    for name, value in values.items():
        text = (str(value).lower() if isinstance(value, bool) else value if isinstance(value, str)
                else repr(float(value)))
        lines.append(f"    {name}: {text}")
    return "\n".join(lines) + "\n"


def tune_imm_switch_rate(args, labelled_bags: list, center_dz: float, measurement: PLKFParams) -> tuple[float, list]:
    """The IMM switch rate (Hz) at which the bags' replayed planar NEES is 4 (the bench's
    tune_switch_rate), with the estimator's configuration (args.estimator_params) and the fitted
    measurement model on top; labelled_bags: (path, truth, frames) of each bag (bag_frames).
    Returns (rate, [(rate, planar NEES), ...])."""
    from .bench import tune_switch_rate
    base = estimator_settings(read_parameter_files([args.estimator_params]), str(args.estimator_params))
    params = replace(base.params, **{k: getattr(measurement, k) for k in MEASUREMENT_PARAMETERS}).validate()
    step_lists = [frame_steps(path, truth, frames) for path, truth, frames in labelled_bags]
    return tune_switch_rate(params, base.imm or IMMParams(), bag_episodes(step_lists), args.range,
                            **replay_options(base, center_dz))


def labelling_center_dz(args) -> float:
    """The labelling options checked; the robots' centre height above the camera, m."""
    require_range("--range", args.range, 0.0, lo_open=True)
    require_range("--gate-widths", args.gate_widths, 0.0, lo_open=True)
    require_range("--max-truth-gap", args.max_truth_gap, 0.0, lo_open=True)
    require_range("--diameter", args.diameter, 0.0, lo_open=True)
    from cbc_sim.camera import load_rig
    return args.robot_height / 2 - load_rig(args.camera_file, args.profile).camera_height_m


def labelling_table(counts: dict, range_m: float) -> tuple:
    return ("Detections labelled against the ground truth",
            ["frames", "without truth", "detections", "rejected (bad fields)", f"on a robot within {range_m:g} m",
             "on a robot beyond", "false (on none)", "recall of the robots in sight within range", "frame period (s)"],
            [[counts["frames"], counts["frames_without_truth"], counts["detections"], counts["rejected"],
              counts["labelled"], counts["beyond_range"], counts["unmatched"], round(counts["recall"], 3),
              round(counts["frame_period_s"], 4)]])


def run_fit(args) -> int:
    center_dz = labelling_center_dz(args)
    labelled, labelled_bags = LabelledErrors(), []
    for episode, bag in enumerate(args.bag):
        truth, frames = bag_frames(bag, args.topic, args.diameter, center_dz, args.range, args.gate_widths,
                                   args.max_truth_gap, labelled)
        frame_errors(truth, frames, args.diameter, episode, labelled)
        if args.tune_switch_rate:      # labelled once, replayed at every bisection step
            labelled_bags.append((bag, truth, frames))
    where = ", ".join(args.bag)
    if labelled.labelled < MIN_LABELLED:
        raise InputError(where, f"/robot_<i>/{args.topic}", f"{labelled.labelled} detections lie on a robot in sight "
                         f"within {args.range:g} m ({labelled.counts()}): expected at least {MIN_LABELLED} to fit "
                         "a noise model")
    base = PLKFParams(diameter_m=args.diameter).validate()
    fit, models = fit_measurement_model(labelled, base)
    counts = labelled.counts()
    figures = {"bags": [str(Path(b)) for b in args.bag], "topic": args.topic, "range_m": args.range,
               "gate_widths": args.gate_widths, "center_dz_m": center_dz, "diameter_m": args.diameter,
               "counts": counts, "errors": fit,
               "models": {name: {k: getattr(p, k) for k in MEASUREMENT_PARAMETERS} for name, p in models.items()}}
    sections = [
        labelling_table(counts, args.range),
        ("Measurement errors (measured - true)",
         ["angle", "mean (mrad)", "std (mrad)", "lag-1 autocorrelation", f"{LONG_RUN_WINDOW_S:g}-s long-run std (mrad)",
          "slow bias std (mrad)", "bias time (s)"],
         [[a, 1e3 * fit[f"{a}_error_mean_rad"], 1e3 * fit[f"{a}_error_std_rad"],
           fit[f"{a}_error_lag1_autocorrelation"], 1e3 * np.sqrt(fit[f"{a}_error_long_run_variance_rad2"]),
           1e3 * np.sqrt(fit[f"{a}_error_bias_variance_rad2"]), fit[f"{a}_error_bias_time_s"]] for a in ANGLES]),
        ("Fitted measurement models (estimator_node parameters)", ["model", *MEASUREMENT_PARAMETERS],
         [[name, *(getattr(p, k) if isinstance(getattr(p, k), bool) else float(getattr(p, k))
                   for k in MEASUREMENT_PARAMETERS)] for name, p in models.items()]),
    ]
    if "bias_considered" not in models:
        sections[-1][2].append(["bias_considered", "not fitted: no pair kept in view long enough for the bias fit"]
                               + [""] * (len(MEASUREMENT_PARAMETERS) - 1))
    files = {name: (p, None) for name, p in models.items()}
    if args.tune_switch_rate:
        if "bias_considered" not in models:
            raise InputError(where, f"/robot_<i>/{args.topic}", "--tune-switch-rate tunes the bias_considered "
                             "model, which these detections are too short to fit")
        rate, tried = tune_imm_switch_rate(args, labelled_bags, center_dz, models["bias_considered"])
        reason = bisection_end_note(tried, 4, "rate")
        chosen = "chosen"
        if reason is not None:
            # A bound, not a solution: say so where the rate is read, not only in the table.
            chosen += f", {reason}"
            print(f"fit-noise: warning: switch rate {rate:.3g} Hz is {reason}", file=sys.stderr)
        figures["switch_rate_tuning"] = {"estimator_params": str(args.estimator_params), "rate_hz": rate,
                                         "search_end": bisection_end(tried, 4),
                                         "tried": [{"rate_hz": r, "planar_anees": a} for r, a in tried]}
        sections.append(("IMM switch rate bisected for a planar NEES of 4 (bias_considered, the bags replayed)",
                         ["switch rate (Hz)", "planar NEES"], [[r, a] for r, a in tried] + [[rate, chosen]]))
        files["bias_considered_imm"] = (models["bias_considered"], {"motion_model": "imm",
                                                                    "imm_switch_rate_hz": rate})
    out = results_dir("noise_fit", args.results)
    for name, (p, motion) in files.items():
        comment = (f"cbc plkf fit-noise: measurement model '{name}' fitted to {counts['labelled']} detections\n"
                   f"of {args.topic} in {where} (noise_fit.md beside this file).\n"
                   "Give it after the estimator's own parameters file; it sets only these parameters.")
        (out / f"estimator_{name}.yaml").write_text(params_yaml(p, comment, motion))
    write_results("noise_fit", "PLKF measurement model fitted to recorded detections", sections, figures,
                  base=args.results, notes="Parameters files: " + ", ".join(f"estimator_{n}.yaml" for n in files))
    return 0


def run_replay(args) -> int:
    center_dz = labelling_center_dz(args)
    specs = args.filter or [f"config={DEFAULT_ESTIMATOR_FILE}"]
    filters = []
    for spec in specs:
        name, sep, files = spec.partition("=")
        if not sep or not name or not files:
            raise ConfigError("--filter", spec, "NAME=FILE[,FILE...] (ROS 2 parameters files, later ones winning)")
        paths = [Path(f) for f in files.split(",")]
        filters.append((name, paths, estimator_settings(read_parameter_files(paths), files)))
    counts = LabelledErrors()
    step_lists = [bag_steps(bag, args.topic, args.diameter, center_dz, args.range, args.gate_widths,
                            args.max_truth_gap, counts) for bag in args.bag]
    if not any(step_lists):
        raise InputError(", ".join(args.bag), f"/robot_<i>/{args.topic}", "no observer has 2 frames with ground "
                         "truth to replay")
    # source_figures tables the baselines of the first filter's run only
    runs = [(name, f"filter_{name}", st.params, st.imm, replay(step_lists, st, args.range, center_dz, k == 0))
            for k, (name, _, st) in enumerate(filters)]
    if not runs[0][4].get("plkf_pos"):
        raise InputError(", ".join(args.bag), f"/robot_<i>/{args.topic}", "no estimate of a robot within "
                         f"{args.range:g} m to score")
    figures = {"bags": [str(Path(b)) for b in args.bag], "topic": args.topic, "range_m": args.range,
               "counts": counts.counts(),
               "filters": {name: {"files": [str(p) for p in paths], "ignored_parameters": st.ignored,
                                  "tracker": st.tracker_options, "min_hits": st.min_hits}
                           for name, paths, st in filters}}
    rows, consistency, axes = source_figures("bag", runs, figures)
    notes = ("Every filter: " + "; ".join(f"{name} = {', '.join(map(str, paths))}"
                                          + (f" (not used: {', '.join(st.ignored)})" if st.ignored else "")
                                          for name, paths, st in filters)
             + f". Each observer's frames replayed through the tracker with its own odometry from the bag and "
               f"scored against the ground truth for robots within {args.range:g} m, the tracks the node publishes "
               "(min_hits measurements or more); the bearing-only KF and raw triangulation with the first filter's "
               "settings, associated by the truth. With one bag the episode interval is undefined (nan).")
    write_results("plkf_replay", "PLKF on a recorded bag's detections, scored against its ground truth",
                  [labelling_table(counts.counts(), args.range),
                   (f"Errors within {args.range:g} m", ERROR_TABLE_COLUMNS, rows),
                   ("PLKF consistency (NEES)", CONSISTENCY_TABLE_COLUMNS, consistency),
                   ("PLKF consistency along single axes: average NEES [track-clustered 95% interval]",
                    AXIS_TABLE_COLUMNS, axes)], figures, args.results, notes)
    return 0


def add_labelling_options(p) -> None:
    p.add_argument("--bag", action="append", required=True,
                   help="bag with /swarm/ground_truth and /robot_<i>/<topic>; repeat for more bags")
    p.add_argument("--topic", default="detections", help="DetectionArray topic under each robot_<i> namespace "
                   "(selected: after attention)")
    p.add_argument("--range", type=float, default=3.0, help="neighbours farther than this are not scored, m")
    p.add_argument("--gate-widths", dest="gate_widths", type=float, default=1.0,
                   help="a detection belongs to a robot only within this many of its angular half-widths")
    p.add_argument("--max-truth-gap", dest="max_truth_gap", type=float, default=0.05,
                   help="ground-truth messages further apart than this around a frame: frame skipped, s "
                        "(between them the truth is interpolated: motion capture at 100 Hz and more)")
    p.add_argument("--diameter", type=float, default=PLKFParams.diameter_m, help="the robots' diameter, m")
    p.add_argument("--robot-height", dest="robot_height", type=float, default=SimParams().robot.height_m,
                   help="the robots' height, m (the bearing points at mid-height)")
    p.add_argument("--camera-file", dest="camera_file", default=None,
                   help="camera YAML for the camera height (default: the simulator's rig)")
    p.add_argument("--profile", default="cpu", help="camera profile in the camera YAML")
    add_jobs_option(p)
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")


def main(argv=None) -> int:
    p = cli_util.parser("cbc plkf", __doc__)
    sub = cli_util.subparsers(p)
    f = cli_util.add_command(sub, "fit-noise", with_jobs(run_fit), "fit the PLKF's measurement noise to a bag's detections "
                             "against its ground truth")
    add_labelling_options(f)
    f.add_argument("--tune-switch-rate", dest="tune_switch_rate", action="store_true",
                   help="also bisect the IMM's switch rate for a planar NEES of 4 by replaying the bags (they need "
                        "/robot_<i>/odom) with --estimator-params and the bias_considered model: writes "
                        "estimator_bias_considered_imm.yaml")
    f.add_argument("--estimator-params", dest="estimator_params", type=Path, default=DEFAULT_ESTIMATOR_FILE,
                   help="the estimator's parameters file the switch-rate tuning starts from")
    r = cli_util.add_command(sub, "replay", with_jobs(run_replay), "replay a bag's detections through the estimator with "
                             "the settings of parameters files; errors and NEES against the ground truth")
    add_labelling_options(r)
    r.add_argument("--filter", action="append", metavar="NAME=FILE[,FILE...]",
                   help="a filter to replay: estimator_node parameters files, later ones winning; repeat to "
                        f"compare (default: config={DEFAULT_ESTIMATOR_FILE})")
    return cli_util.run(p, argv)


if __name__ == "__main__":
    raise SystemExit(main())
