"""`cbc bench plkf`: neighbour estimation on the simulator, PLKF against two baselines.

Episodes of the expert `two_groups` scenario at 30 Hz; every robot measures its
neighbours with its own odometry and one of two measurement sources, each episode
recorded once so that every filter runs on the very same measurements:
  synthetic  every neighbour it can see (within the detection range, line of sight not
             blocked) at the PLKF's noise model (bearing std sqrt(sigma_mu^2) per axis,
             field angle std sqrt(sigma_omega^2)): the filter's own assumptions;
  detector   the chain's real measurements: the four camera frames rendered as sim_node
             renders them, stitched, the detector ONNX model, boxes turned into bearings
             and field angles as detector_node does.  Every box goes to the tracker (no
             attention); each is scored against the robot whose pixels in the renderer's id
             buffer best match it (box_robots), and a box on no robot measures no error.
Methods, on the same measurements:
  PLKF                 the tracker of this package (association, births, coasting);
  bearing-only KF      an EKF on azimuth/elevation only (box size unused);
  raw triangulation    z = (l / theta) g per frame, velocity by frame differences.
A third table measures the measurements themselves (recall of the visible neighbours,
false boxes, the azimuth, elevation and field-angle errors: bias, std and lag-1
autocorrelation from frame to frame), i.e. what R should assume; on the detector
a PLKF and the PLKF-IMM with R's two noise levels fitted to the detector (on the tuning
seeds; every fit of the measurement model is cbc_estimation.noise_fit's) run too, and the
IMM with R fitted to the errors' long-run variance, counting their correlation from frame
to frame (frame_correlated_r), once as it is and once with R's vertical
entry from the elevation errors' 2-s means (window_long_run_variance: their bias persists
longer than a lag-1 model says, and a ground robot's relative z is averaged over seconds);
and the IMM with the errors split into a slowly varying bias that the filter estimates as
states of its own and a fast rest for R, its frame-to-frame correlation counted
(gauss_markov_fit, bias_model_r; cbc_estimation.plkf), the same with the bias as consider
states, and that one again with the IMM's switch rate bisected on the tuning episodes for a
planar NEES of 4, as the tuned Q's scale is (tune_switch_rate): at the default rate group I's
flocking robots keep a share in the jump mode, which makes the velocity cautious; and last
with every measurement-error variance scaled on the tuning episodes for a position NEES of 3
(tune_r_scale, scaled_r), then the switch rate bisected again: fitted on the very episodes it
is scored on, that filter's position NEES was still 3.19-3.50.
Errors are taken against the true relative position (robot centre at mid-height, from
the camera) and the true relative velocity in the observer's body frame, for
neighbours within 3 m; "converged" leaves out each track's first second, and "converged, in
full view" also the samples of a neighbour partly behind a nearer robot (cbc_sim.graphs.
hidden_by_nearer: its box is narrower, its range too far; the synthetic camera's neighbours are
either seen whole or not at all, the detector's are not).  NEES is the
PLKF's normalised estimation error squared on the 6-D state and its parts, compared with
the 95% two-sided chi-square band of its average (a band that treats the samples as
independent; they are correlated in time, so it is narrower than it should be), and with
a 95% interval of that average that treats each track as one cluster of correlated
samples (cluster-robust standard error): "dof in track CI" is the consistency test that
these correlated samples support if tracks are independent.  The tracks of one episode share
its scenes and the detector's errors there, and episodes differ by more than the track
interval holds (seeds 10-13, the considered-bias IMM: position NEES 2.93-3.77 per episode),
so the same interval is also given with each episode as one cluster (Student's t over the
episodes): "dof in episode CI", a weak test with 4 episodes, the one their spread supports.
The per-axis table splits the position NEES along the
true line of sight (radial), across it (tangential) and along z, 1 dof each, and gives the
planar velocity's (2 dof): which axis makes a filter cautious or overconfident (a filter's
position NEES can hold its 3 with one axis at half its share and another above it).
The statistics are cbc_estimation.consistency's.  A third test is the textbook one
(Bar-Shalom): `--mc-runs`
independent synthetic episodes (each its own start, walker turns and noise; the robots keep
their roles), and at every (observer, neighbour, step) the NEES averaged over the runs is
compared with the band of chi^2(m dof) / m; a consistent filter has about 95% of these cells
in band.  It needs no independence between the steps of a track, and it tells a filter whose
covariance is right on average from one that is right at every step; it is broken down by
pairs (group I's flocking robots, group II's random walkers), whose motions differ.

Process noise: the PLKF runs three times on the same measurements: with the paper's Q, with
Q tuned for these robots: the paper's (sigma_p^2, sigma_v^2) times one scale, found by
bisection on the synthetic measurements of other episodes (seeds + 1000) so that the
average planar NEES (x, y, vx, vy) equals its 4 degrees of freedom (planar, because the
robots drive on the ground: their z and vz are exactly constant, so the vz part of the
NEES is near 0 for any Q), and as an IMM of several Q (cbc_estimation.imm, `--no-imm` to
skip it), the paper's R.

Free-running cameras (`--camera-delays-ms`, e.g. config/free_running_cameras.yaml's phases):
camera k's frame is captured its delay before each step, the world drawn as it was then
(linear between the two steps, as sim_node draws it).  A synthetic detection is where its
neighbour was when the camera it lies in captured; a detector box is stamped as
detector_node stamps it (the mean of its two sides' cameras).  The filters take each
detection's age (tracks.py step 1, the PLKF's measurement model); one more row runs the
paper-Q PLKF with every detection taken at its frame's stamp, as before the capture stamps.
The measurements table scores each detection against the truth at its capture.

Goal (issue 6, the paper's figure): mean position error <= 0.078 m, std <= 0.035 m.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.errors import ConfigError, InputError, require_range
from cbc_sim.graphs import hidden_by_nearer, vision_graph
from cbc_sim.kinematics import rotate
from cbc_sim.params import SimParams
from cbc_sim.results import results_dir, write_results
from cbc_sim.scenarios import make_swarm
from cbc_sim.sim_world import capture_poses, checked_camera_delays

from .bearing_only import BearingOnlyKF
from .consistency import (average_band, axis_nees, bisect_nees, bisection_end, bisection_end_note, clustered_mean_ci,
                          monte_carlo_cells)
from .imm import IMMParams
from .labelled_errors import angle_errors, body_position
from .noise_fit import (ANGLES, BIAS_FIT_MAX_LAG_S, LONG_RUN_WINDOW_S, bias_model_r, error_figures, frame_correlated_r,
                        has_bias_fit, scaled_r, white_r)
from .parallel import add_jobs_option, call_all, jobs_note, with_jobs
from .plkf import PLKFParams, bearing_at_frame, pseudo_measurement, vector_length, yaw_rotation
from .synthetic import noisy_detection
from .tracks import Detection, Tracker

GOAL_MEAN_M, GOAL_STD_M = 0.078, 0.035
MONTE_CARLO_SEED_OFFSET = 2000      # the Monte Carlo runs' seeds: --seed + 2000, + 2001, ...
CONVERGE_S = 1.0
CENTER_DZ_M = SimParams().robot.height_m / 2 - 0.2     # robot centre relative to the camera height
SIM_DT_S = SimParams().dt_s                            # the episodes' step


def relative_truth(pos, yaw, vel, i, j, center_dz):
    """True relative position (3-D, camera to centre: labelled_errors.body_position) and velocity
    of j in i's body frame."""
    return body_position(pos, yaw, i, j, center_dz), np.append(rotate(vel[j] - vel[i], -yaw[i]), 0.0)


@dataclass
class Observation:
    """What robot i measures at one step: (unit bearing [3], field angle rad, true robot or -1) per
    detection, and the robots it could see (within range, line of sight free); capture_ages_s: per
    detection, how long before the step its camera frame was captured (None: none, every frame
    of the step captured at once); seams: per detection, where its box lies against the seams
    of two cameras (SEAM_KINDS; None: not a detector's boxes)."""
    detections: list
    visible: np.ndarray
    capture_ages_s: list | None = None
    seams: list | None = None


# A detector box against the seams of two cameras: across one, one side ending at one (within
# HeightCue.seam_margin_px), or neither (cbc_perception.stitch.box_seams).
SEAM_KINDS = ("across a seam", "ending at a seam", "elsewhere")


def seam_kinds(across: np.ndarray, left: np.ndarray, right: np.ndarray) -> list[str]:
    """SEAM_KINDS label per box from whether it lies across a seam and whether its sides end at one."""
    return [SEAM_KINDS[0] if a else SEAM_KINDS[1] if (l or r) else SEAM_KINDS[2]
            for a, l, r in zip(across, left, right)]


@dataclass
class Step:
    t_s: float
    pos: np.ndarray             # [N, 2] world
    yaw: np.ndarray             # [N]
    vel: np.ndarray             # [N, 2] world
    yaw_rate: np.ndarray        # [N] rad/s
    odom_cmd: np.ndarray        # [N, 2] body-frame velocity command of the last step (odometry)
    observations: list          # [N] Observation
    group: np.ndarray           # [N] the episode's groups: 1 = group I (flocking), 2 = group II (walkers)
    previous_pose: tuple | None = None   # (pos [N, 2], yaw [N]) of the step before (free-running cameras)

    def relative_position_at(self, i: int, j: int, age_s: float, center_dz_m: float = CENTER_DZ_M) -> np.ndarray:
        """j's true position (camera to centre, m) in i's body frame age_s before this step, as a
        camera captured it then (the poses linear between the two steps: capture_poses)."""
        pos, yaw = self.pos, self.yaw
        if age_s:
            (pos, yaw), = capture_poses(self.previous_pose, (pos, yaw), np.array([age_s]), SIM_DT_S)
        return relative_truth(pos, yaw, self.vel, i, j, center_dz_m)[0]


class SyntheticCamera:
    """Detections of every visible neighbour at the PLKF's noise model (cbc_estimation.synthetic).
    delays_s (free-running cameras, one per camera of the cpu rig): each neighbour is measured
    where it was when the camera it lies in (the nearest optical axis at the step) captured its
    frame, and carries that age."""

    def __init__(self, params: PLKFParams, delays_s: np.ndarray | None = None) -> None:
        self.params = params
        self.delays_s = delays_s
        if delays_s is not None:
            from cbc_perception.stitch import camera_of_bearing
            from cbc_sim.camera import load_rig
            rig = load_rig(None, "cpu")
            self.camera_of = lambda p: int(camera_of_bearing(rig, p))

    def observe(self, step: Step, visible, rng) -> list:
        out = []
        for i in range(len(step.pos)):
            sources = np.nonzero(visible[i])[0]
            dets, ages_s = [], []
            for j in sources:
                p = step.relative_position_at(i, j, 0.0)
                if self.delays_s is not None:
                    ages_s.append(float(self.delays_s[self.camera_of(p)]))
                    p = step.relative_position_at(i, j, ages_s[-1])
                g, th = noisy_detection(p, self.params, rng)
                dets.append((g, th, int(j)))
            out.append(Observation(dets, sources, ages_s if self.delays_s is not None else None))
        return out


class DetectorCamera:
    """The chain's own measurements: every robot's four camera frames rendered as the simulator
    node renders them, stitched, run through the detector ONNX model and turned into bearings and
    field angles by the detector node's conversion (cbc_perception.detector.panorama_measurements).
    Each box is labelled with the robot whose pixels in the renderer's id buffer best match it
    (box_robots; -1: a box on no robot, a false detection), for scoring only."""

    def __init__(self, model: Path, seed: int, profile: str = "cpu", noise_std: float = 2.0,
                 threads: int = 2, delays_s: np.ndarray | None = None, height_weight: float | None = None) -> None:
        """delays_s: free-running cameras (one per camera): camera k drawn delays_s[k] before
        the step, each box stamped as detector_node stamps it (stitch.box_capture_stamps_ns).
        height_weight: a whole box's height's weight in its field angle (detector.HeightCue;
        None: the model's, as detector_node's field_angle_height_weight -1)."""
        from cbc_perception.detector import panorama_measurements
        from cbc_perception.detector_cli import OnnxDetector
        from cbc_perception.stitch import Stitcher
        from cbc_sim.camera import load_rig
        from cbc_sim.render import Renderer, RenderOptions
        self.panorama_measurements = panorama_measurements
        self.detector = OnnxDetector(model, threads)
        self.rig = load_rig(None, profile)
        robot = SimParams().robot       # as detector_node's defaults
        self.height_cue = self.detector.height_cue(self.rig, robot.height_m, robot.diameter_m,
                                                   height_weight=height_weight)
        self.stitcher = Stitcher(self.rig)
        self.renderer = Renderer(self.rig, robot, seed, RenderOptions(randomize=False, noise_std=noise_std))
        self.delays_s = delays_s

    def observe(self, step: Step, visible, rng) -> list:
        from cbc_perception.stitch import CameraCaptures
        if self.delays_s is None:
            frames, id_frames, _ = self.renderer.render_swarm(step.pos, step.yaw)
            captures = CameraCaptures(self.rig, np.zeros(len(self.rig.cameras), np.int64))
        else:
            frames, id_frames = self.renderer.render_swarm_per_camera(
                capture_poses(step.previous_pose, (step.pos, step.yaw), self.delays_s, SIM_DT_S))
            captures = CameraCaptures(self.rig, -np.round(self.delays_s * 1e9).astype(np.int64))  # relative to the step
        out = []
        for i in range(len(step.pos)):
            pano, _ = self.stitcher.stitch(list(frames[i]))
            ids = self.stitcher.stitch_ids(id_frames[i])
            boxes, _, bearings, angles = self.panorama_measurements(*self.detector.detect(pano), self.rig.panorama,
                                                                    height_cue=self.height_cue, captures=captures)
            dets = [(g, float(th), j) for g, th, j in zip(bearings, angles, box_robots(ids, boxes))]
            ages_s = None if self.delays_s is None else (-1e-9 * captures.box_stamps_ns(boxes)).tolist()
            seams = seam_kinds(*captures.box_seams(boxes, self.height_cue.seam_margin_px))
            out.append(Observation(dets, np.nonzero(visible[i])[0], ages_s, seams))
        return out


def box_robots(id_panorama: np.ndarray, boxes: np.ndarray) -> list[int]:
    """For each box (panorama px), the robot whose visible pixels (id buffer) best match it, or
    -1 when the box covers no robot.

    Best match = the highest intersection over union of the box and the robot's pixels, not
    the most pixels in the box: a far robot peeking out beside a near one gets a small box
    that may hold as many of the near robot's pixels as of its own (at 3.5-4 m behind a
    robot 0.7 m away, 18 against 18), and is the far robot's measurement."""
    h, w = id_panorama.shape
    visible = np.bincount(id_panorama.ravel(), minlength=256)[1:]       # once per panorama
    out = []
    for box in np.asarray(boxes, float).reshape(-1, 4):
        x0, y0 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
        x1, y1 = min(int(np.ceil(box[2])), w), min(int(np.ceil(box[3])), h)
        inside = np.bincount(id_panorama[y0:y1, x0:x1].ravel(), minlength=256)[1:]
        area = max(x1 - x0, 0) * max(y1 - y0, 0)
        out.append(int((inside / np.maximum(visible + area - inside, 1)).argmax()) if inside.any() else -1)
    return out


def record_episode(seed: int, duration_s: float, camera, detection_range_m: float) -> list:
    """One expert two_groups episode at 30 Hz with every robot's observations, so that every
    filter runs on the very same measurements."""
    sim = SimParams()
    sim.scenario.name = "two_groups"
    sim.validate()
    rng = np.random.default_rng(seed)
    swarm = make_swarm(sim, 1, rng)
    cmd = np.zeros((swarm.n_agents, 3))
    steps = []
    previous_pose = (swarm.pos[0].copy(), swarm.yaw[0].copy())    # the first step has nothing before it
    for k in range(int(duration_s / sim.dt_s)):
        pos, yaw, vel = swarm.pos[0].copy(), swarm.yaw[0].copy(), swarm.vel[0].copy()
        # odometry measures the rotation that happened (heading disturbance included)
        yaw_rate = np.zeros(len(pos)) if swarm.yaw_rate is None else swarm.yaw_rate[0].copy()
        visible = vision_graph(swarm.pos, swarm.mask, detection_range_m, sim.robot.diameter_m)[0]
        step = Step(k * sim.dt_s, pos, yaw, vel, yaw_rate, cmd[:, :2].copy(), [], swarm.group[0], previous_pose)
        step.observations = camera.observe(step, visible, rng)
        steps.append(step)
        previous_pose = (pos, yaw)
        cmd_all, _ = swarm.expert_command()
        swarm.step(cmd_all)
        cmd = cmd_all[0]
    return steps


def pair_group(group: np.ndarray, i: int, j: int) -> str:
    """Which pairs (observer i, neighbour j) of two_groups a figure is about."""
    if group[i] == group[j]:
        return "group I" if group[i] == 1 else "group II"
    return "across groups"


def run_filters(steps: list, params: PLKFParams, detection_range_m: float, baselines: bool = True,
                episode: int = 0, imm: IMMParams | None = None, tracker_options: dict | None = None,
                center_dz_m: float = CENTER_DZ_M, min_hits: int = 1) -> dict:
    """Every filter over one recorded episode; errors against the truth of the robot each
    detection comes from, for neighbours within the detection range.  imm: the tracker's
    IMM modes (None: one PLKF per track); tracker_options: Tracker's other settings (default
    a 1-s timeout, the rest Tracker's defaults); center_dz_m: the robots' centre above the
    camera, m; min_hits: PLKF tracks with fewer measurements are not scored (estimator_node
    does not publish them; 1: every track, the bench's own figures)."""
    n = len(steps[0].pos)
    dt = steps[1].t_s - steps[0].t_s if len(steps) > 1 else SIM_DT_S
    trackers = [Tracker(params, imm=imm, **{"timeout_s": 1.0, **(tracker_options or {})}) for _ in range(n)]
    bearing_only = [dict() for _ in range(n)]          # source -> (filter, born_s)
    raw_prev = [dict() for _ in range(n)]              # source -> z
    out = defaultdict(list)
    odom_before = np.zeros_like(steps[0].odom_cmd)      # the command before the first step: none
    every_robot = np.ones((1, n), bool)
    for step in steps:
        t, pos, yaw, vel = step.t_s, step.pos, step.yaw, step.vel
        # a neighbour partly behind a nearer one shows a narrower box: a range too far
        partly_hidden = hidden_by_nearer(pos[None], every_robot, params.diameter_m, True)[0]
        for i in range(n):
            obs = step.observations[i]
            labels = [j for _, _, j in obs.detections]
            truths = {j: relative_truth(pos, yaw, vel, i, j, center_dz_m) for j in set(labels) if j >= 0}
            tr = trackers[i]
            tr.set_odometry(step.odom_cmd[i], float(step.yaw_rate[i]))
            ages_s = obs.capture_ages_s or [0.0] * len(obs.detections)
            tr.step(t, [Detection(g, th, capture_age_s=a) for (g, th, _), a in zip(obs.detections, ages_s)])
            # the baselines take each bearing at the step's stamp, as the tracker does
            at_step = [(bearing_at_frame(g, a, float(step.yaw_rate[i])), th, j)
                       for (g, th, j), a in zip(obs.detections, ages_s)]
            for track in tr.tracks:
                if track.detection_index < 0 or labels[track.detection_index] < 0 or track.hits < min_hits:
                    continue                     # coasting, measured by a false box, or not published yet
                p_true, v_true = truths[labels[track.detection_index]]
                if vector_length(p_true[:2]) > detection_range_m:
                    continue
                err = np.concatenate((track.filter.position - p_true, track.filter.velocity - v_true))
                out["plkf_pos"].append(vector_length(err[:3]))
                out["plkf_vel"].append(vector_length(err[3:5]))
                out["plkf_conv"].append(t - track.born_s >= CONVERGE_S)
                out["plkf_hidden"].append(bool(partly_hidden[i, labels[track.detection_index]]))
                out["plkf_track"].append((episode, i, track.track_id))
                out["plkf_cell"].append((i, labels[track.detection_index], round(t / dt)))
                out["plkf_pairs"].append(pair_group(step.group, i, labels[track.detection_index]))
                P = track.filter.covariance
                out["plkf_nees"].append(float(err @ np.linalg.solve(P, err)))
                out["plkf_nees_pos"].append(float(err[:3] @ np.linalg.solve(P[:3, :3], err[:3])))
                out["plkf_nees_vel"].append(float(err[3:] @ np.linalg.solve(P[3:, 3:], err[3:])))
                planar = [0, 1, 3, 4]            # the robots move in the plane: z and vz are known
                out["plkf_nees_planar"].append(float(err[planar] @ np.linalg.solve(P[np.ix_(planar, planar)],
                                                                                   err[planar])))
                for key, nees in axis_nees(err, P, p_true).items():
                    out[key].append(nees)
            if not baselines:
                continue
            # bearing-only EKF, associated by the true source (an easier task than the PLKF's)
            dyaw = float(step.yaw_rate[i]) * dt
            bo = bearing_only[i]
            for j in list(bo):
                if j not in truths:
                    del bo[j]
            rp, new = raw_prev[i], {}
            for g, th, j in at_step:
                if j < 0 or j in new:
                    continue                   # a false box, or a second box on the same robot
                p_true, v_true = truths[j]
                if j in bo:
                    f, born = bo[j]
                    f.predict(dt, dyaw, np.r_[odom_before[i], 0.0], np.r_[step.odom_cmd[i], 0.0])
                    f.update(g)
                else:
                    bo[j] = (BearingOnlyKF(g, params), t)
                f, born = bo[j]
                z = pseudo_measurement(g, th, params.diameter_m)
                new[j] = z
                if vector_length(p_true[:2]) > detection_range_m:
                    continue
                out["bo_pos"].append(vector_length(f.position - p_true))
                out["bo_vel"].append(vector_length((f.velocity - v_true)[:2]))
                out["bo_conv"].append(t - born >= CONVERGE_S)
                # raw per-frame triangulation
                out["raw_pos"].append(vector_length(z - p_true))
                if j in rp:
                    z_prev = yaw_rotation(-dyaw) @ rp[j]
                    out["raw_vel"].append(vector_length(((z - z_prev) / dt - v_true)[:2]))
            raw_prev[i] = new
        odom_before = step.odom_cmd
    out["rejections"] = [sum(tr.rejections.total for tr in trackers)]
    out["tracks_started"] = [sum(tr.next_id for tr in trackers)]
    out["gate_misses"] = [sum(tr.association.gate_misses for tr in trackers)]
    out["gate_miss_restarts"] = [sum(tr.association.restarts for tr in trackers)]
    return out


# (key in run_filters' output, degrees of freedom, label) of the NEES along single axes: where
# a filter's inconsistency sits (the line of sight, across it, the vertical, the planar velocity)
AXIS_NEES_PARTS = (("plkf_nees_radial", 1, "radial"), ("plkf_nees_tangential", 1, "tangential"),
                   ("plkf_nees_vertical", 1, "vertical"), ("plkf_nees_planar_velocity", 2, "planar velocity"))


def measurement_figures(records: list) -> dict:
    """How good the measurements themselves are, against the truth of the robot each comes from:
    detection recall of the visible neighbours (Observation.visible: within the detection
    range, line of sight free), false boxes, and the bearing and field-angle errors (the R
    model's sigma_mu and sigma_omega, measured).  The errors are broken down into azimuth,
    elevation and field angle: noise_fit.error_figures (their bias, spread, correlation from
    frame to frame, and the slow bias it fits); "by_seam" (where the observations have seams):
    per SEAM_KINDS the errors' mean and std (rad) and their number n.  Every box on a robot is
    scored: a robot boxed twice in a frame (a torn robot on a seam of free-running cameras)
    reaches the tracker twice, so both boxes' errors count ("second_boxes": how many such
    boxes); a second box's errors form a series of their own for the correlations."""
    diameter = PLKFParams().diameter_m
    visible = found = false = boxes = 0
    # errors: (episode, i, j, box, step) -> (azimuth, elevation, field angle); box counts j's boxes
    # in that frame (0: its first), so that a robot boxed twice has both boxes scored, each its own series
    bearing_err, errors = [], {}
    by_seam = {kind: [] for kind in SEAM_KINDS}
    for e, steps in enumerate(records):
        for k, step in enumerate(steps):
            for i, obs in enumerate(step.observations):
                near = set(obs.visible.tolist())
                labels = {j for _, _, j in obs.detections}
                visible += len(near)
                found += sum(j in labels for j in near)
                boxes += len(obs.detections)
                false += sum(j < 0 for _, _, j in obs.detections)
                ages_s = obs.capture_ages_s or [0.0] * len(obs.detections)
                seams = obs.seams or [None] * len(obs.detections)
                boxes_on = defaultdict(int)
                for (g, th, j), age_s, seam in zip(obs.detections, ages_s, seams):
                    if j < 0 or j not in near:
                        continue
                    # against the truth when its camera captured it, in the body frame then
                    p = step.relative_position_at(i, j, age_s)
                    true_bearing = p / np.linalg.norm(p)
                    bearing_err.append(np.arccos(np.clip(g @ true_bearing, -1.0, 1.0)))
                    error = errors[(e, i, j, boxes_on[j], k)] = angle_errors(g, th, p, diameter)
                    boxes_on[j] += 1
                    if seam is not None:
                        by_seam[seam].append(error)
    be = np.asarray(bearing_err)
    out = {"visible_within_range": visible, "recall": found / max(visible, 1), "boxes": boxes,
           "second_boxes": sum(key[3] > 0 for key in errors),
           "false_boxes": false, "false_box_share": false / max(boxes, 1),
           "bearing_error_rms_rad": float(np.sqrt(np.mean(be ** 2))) if be.size else float("nan"), "n": int(be.size)}
    window = int(round(LONG_RUN_WINDOW_S / SIM_DT_S))
    out.update(error_figures(errors, SIM_DT_S, window))
    out["long_run_window_frames"] = window
    if any(by_seam.values()):
        out["by_seam"] = {kind: seam_error_figures(v) for kind, v in by_seam.items()}
    return out


def seam_error_figures(errors: list) -> dict:
    """Mean and std (rad) of (azimuth, elevation, field angle) errors [n, 3], and n."""
    x = np.asarray(errors, float).reshape(-1, 3)
    out = {"n": len(x)}
    for c, name in enumerate(ANGLES):
        out[f"{name}_error_mean_rad"] = float(x[:, c].mean()) if len(x) else float("nan")
        out[f"{name}_error_std_rad"] = float(x[:, c].std()) if len(x) else float("nan")
    return out


def monte_carlo_episodes(seed: int, runs: int, duration_s: float, params: PLKFParams, range_m: float,
                         delays_s: np.ndarray | None = None) -> list:
    """`runs` independent episodes (seeds seed, seed + 1, ...) measured by the synthetic camera:
    each run its own truth (start, walkers' turns) and its own measurement noise, as
    Bar-Shalom's Monte Carlo runs draw both the process and the measurement noise anew."""
    return [record_episode(seed + r, duration_s, SyntheticCamera(params, delays_s), range_m) for r in range(runs)]


def monte_carlo_nees(params: PLKFParams, runs: list, range_m: float, min_share: float = 0.9,
                     imm: IMMParams | None = None) -> dict:
    """Bar-Shalom's NEES test (consistency.monte_carlo_cells) over `runs`: episodes of
    independent truth and noise, the robots in the same roles, a cell being (observer,
    neighbour, step).  The truth must be drawn anew in every run: with one truth measured many
    times, the part of the error that comes from the neighbour's own motion (which the
    filter's Q accounts for) is the same in every run and does not average out, so a
    consistent filter fails the test wherever Q matters.  Returns {part key: {pairs:
    figures}}, pairs "all" and each pair_group."""
    parts = [part for part in NEES_PARTS if part[0] in MONTE_CARLO_PARTS]
    cells = defaultdict(lambda: defaultdict(list))
    pairs_of = {}
    by_run = call_all(run_filters, [((steps, params, range_m), {"baselines": False, "episode": run, "imm": imm})
                                    for run, steps in enumerate(runs)])
    for merged in by_run:
        for cell, pairs in zip(merged["plkf_cell"], merged["plkf_pairs"]):
            pairs_of[cell] = pairs                  # the robots' roles are the same in every run
        for key, _, _ in parts:
            for cell, value in zip(merged["plkf_cell"], merged[key]):
                cells[key][cell].append(value)
    return {key: {group: {"part": label, **figures} for group, figures in
                  monte_carlo_cells(cells[key], pairs_of, dof, len(runs), min_share).items()}
            for key, dof, label in parts}


def stats(values, mask=None) -> tuple[float, float, int]:
    a = np.asarray(values, float)
    if mask is not None:
        a = a[np.asarray(mask, bool)]
    return (float(a.mean()), float(a.std()), int(a.size)) if a.size else (float("nan"), float("nan"), 0)


def simulate(params: PLKFParams, records: dict | list, range_m: float, baselines: bool = True,
             imm: IMMParams | None = None, **run_options) -> dict:
    """Every filter over recorded episodes {seed: steps} (or (episode, steps) pairs, where one
    episode may hold several step lists), the figures pooled; run_options: run_filters'
    tracker_options, center_dz_m and min_hits."""
    return simulate_all(records, range_m, [dict(params=params, baselines=baselines, imm=imm, **run_options)])[0]


def simulate_all(records: dict | list, range_m: float, settings: list[dict]) -> list[dict]:
    """simulate for each of several filter settings (run_filters' keywords: params, and
    baselines, imm, tracker_options, center_dz_m, min_hits) over the same episodes, every
    (setting, episode) pair a call of its own on the workers (cbc_estimation.parallel);
    the pooled figures in the order of `settings`."""
    episodes = list(records.items() if isinstance(records, dict) else records)
    per_episode = call_all(run_filters, [((steps,), {**setting, "detection_range_m": range_m, "episode": seed})
                                         for setting in settings for seed, steps in episodes])
    pooled = []
    for k in range(len(settings)):
        merged = defaultdict(list)
        for out in per_episode[k * len(episodes):(k + 1) * len(episodes)]:
            for key, val in out.items():
                merged[key] += val
        pooled.append(merged)
    return pooled


def scaled_q(params: PLKFParams, scale: float) -> PLKFParams:
    return replace(params, sigma_p2=params.sigma_p2 * scale, sigma_v2=params.sigma_v2 * scale).validate()


def bisection_figures(tried: list, setting: str, nees: str) -> list:
    """bisect_nees' (setting, anees) pairs as JSON records {setting: ..., nees: ...}."""
    return [{setting: a, nees: b} for a, b in tried]


def tune_q_scale(params: PLKFParams, records: dict, range_m: float, iterations: int = 8) -> tuple[float, list]:
    """Scale of (sigma_p^2, sigma_v^2) at which the average planar NEES is 4 (its dof):
    bisection on log10(scale) in [-4, 0] (a larger Q makes the filter more cautious).
    Returns (scale, [(scale, anees), ...])."""
    return bisect_nees(lambda scale: np.mean(simulate(scaled_q(params, scale), records, range_m,
                                                      baselines=False)["plkf_nees_planar"]),
                       4, -4.0, 0.0, iterations)


def tune_switch_rate(params: PLKFParams, imm: IMMParams, records: dict | list, range_m: float,
                     iterations: int = 7, **run_options) -> tuple[float, list]:
    """The IMM's switch rate (Hz) at which the average planar NEES is 4: bisection on its
    log10 in [log10 0.05, log10 2] (a mode left more often makes the mixture more cautious).
    Returns (rate, [(rate, anees), ...]).  run_options: run_filters' (through simulate)."""
    def planar(rate: float) -> float:
        return np.mean(simulate(params, records, range_m, baselines=False,
                                imm=replace(imm, switch_rate_hz=rate), **run_options)["plkf_nees_planar"])
    return bisect_nees(planar, 4, np.log10(0.05), np.log10(2.0), iterations)


def tune_r_scale(params: PLKFParams, imm: IMMParams, records: dict, range_m: float,
                 iterations: int = 7) -> tuple[float, list]:
    """The scale of every measurement-error variance (scaled_r) at which the IMM's average
    position NEES is 3 (at imm's switch rate): bisection on its log10 in [-0.5, 1].  Why: scored
    on the very episodes its levels were fitted on, the considered-bias IMM's position NEES was
    still 3.19-3.50 (seeds 1000-1001, 1010-1011, at 0.404 Hz, 2026-12-18), so the fitted levels
    fall short of what the filter needs, as the position's radial and vertical parts (1.3 of 1
    each on seeds 10-13) said.  Returns (scale, [(scale, anees), ...])."""
    def position(scale: float) -> float:
        return np.mean(simulate(scaled_r(params, scale), records, range_m, baselines=False,
                                imm=imm)["plkf_nees_pos"])
    return bisect_nees(position, 3, -0.5, 1.0, iterations)


def search_end_suffix(tried: list, dof: int, setting: str) -> str:
    """' (the search's upper end: ...)' for a row label when the bisection never bracketed its
    dof, else '': a tuned value that is only the search's bound is not shown as a fit."""
    note = bisection_end_note(tried, dof, setting)
    return "" if note is None else f" ({note})"


ERROR_COLUMNS = ["pos mean (m)", "pos std (m)", "pos median (m)", "pos p95 (m)", "vel mean (m/s)",
                 "vel std (m/s)", "n"]
ERROR_KEYS = ["pos_mean_m", "pos_std_m", "pos_median_m", "pos_p95_m", "vel_mean_mps", "vel_std_mps", "n"]


def error_summary(pos, vel, mask=None) -> dict:
    """Position and velocity error figures; the median and 95th percentile because the
    detector's errors are heavy-tailed (a mean and std alone hide that)."""
    pm, ps, cnt = stats(pos, mask)
    vm, vs, _ = stats(vel, mask)
    a = np.asarray(pos, float)
    if mask is not None:
        a = a[np.asarray(mask, bool)]
    med, p95 = (float(np.median(a)), float(np.percentile(a, 95))) if a.size else (float("nan"), float("nan"))
    return dict(zip(ERROR_KEYS, [pm, ps, med, p95, vm, vs, cnt]))


def error_rows(name: str, key: str, merged: dict, figures: dict, figure_key: str, converged: bool = True) -> list:
    """Rows of every sample ("all"), of the converged ones (each track's first CONVERGE_S left
    out) and, where the samples say which neighbours were partly behind a nearer robot
    (`<key>_hidden`), of the converged ones in full view: a partly hidden robot's narrower box
    reads too far, and those few samples (0.25% of a flocking replay's, 2026-12-21) carried half
    of its squared position error."""
    rows = []
    parts = [("all", "all", None)]          # (row label, figure key suffix, samples)
    if converged:
        conv = np.asarray(merged[f"{key}_conv"], bool)
        parts.append(("converged", "converged", conv))
        if f"{key}_hidden" in merged:
            parts.append(("converged, in full view", "converged_full_view",
                          conv & ~np.asarray(merged[f"{key}_hidden"], bool)))
    for label, suffix, mask in parts:
        f = figures[f"{figure_key}_{suffix}"] = error_summary(merged[f"{key}_pos"], merged[f"{key}_vel"], mask)
        rows.append([name, label] + [f[k] for k in ERROR_KEYS])
    return rows


# (key in run_filters' output, degrees of freedom, label) of each NEES part
NEES_PARTS = (("plkf_nees", 6, "state (6-D)"), ("plkf_nees_pos", 3, "position (3-D)"),
              ("plkf_nees_vel", 3, "velocity (3-D)"), ("plkf_nees_planar", 4, "planar (x, y, vx, vy)"))
MONTE_CARLO_PARTS = ("plkf_nees_pos", "plkf_nees_planar")


NEES_FIELDS = ["average", "average_converged", "median", "band_low", "band_high", "dof", "in_band", "track_ci_low",
               "track_ci_high", "dof_in_track_ci", "episode_ci_low", "episode_ci_high",
               "dof_in_episode_ci"]      # consistency_rows' columns after name and part


def consistency_rows(name: str, merged: dict, parts: tuple = NEES_PARTS) -> list:
    """One row per NEES part of `parts`: [name, label] + the NEES_FIELDS."""
    conv = np.asarray(merged["plkf_conv"], bool)
    tracks = merged["plkf_track"]
    episodes = [(track[0],) for track in tracks]
    rows = []
    for key, dof, label in parts:
        values = np.asarray(merged[key])
        k = len(values)
        lo, hi = average_band(dof, k)
        mean = float(values.mean())
        ci_lo, ci_hi = clustered_mean_ci(values, tracks)
        ep_lo, ep_hi = clustered_mean_ci(values, episodes, few_clusters=True)
        rows.append([name, label, mean, float(values[conv].mean()), float(np.median(values)), lo, hi, dof,
                     "yes" if lo <= mean <= hi else "no", ci_lo, ci_hi, "yes" if ci_lo <= dof <= ci_hi else "no",
                     ep_lo, ep_hi, "yes" if ep_lo <= dof <= ep_hi else "no"])
    return rows


# the columns of source_figures' three tables
ERROR_TABLE_COLUMNS = ["measurements", "method", "samples"] + ERROR_COLUMNS + ["tracks started", "gate misses"]
CONSISTENCY_TABLE_COLUMNS = ["measurements", "filter", "part", "average", "average (converged)", "median",
                             "95% band low", "95% band high", "dof", "average in band", "track CI low",
                             "track CI high", "dof in track CI", "episode CI low", "episode CI high",
                             "dof in episode CI"]
AXIS_TABLE_COLUMNS = ["measurements", "filter"] + [f"{label} ({dof} dof)" for _, dof, label in AXIS_NEES_PARTS]


def source_figures(label: str, merged_by_filter: list, figures: dict) -> tuple[list, list, list]:
    """Error, NEES and per-axis NEES rows of one measurement source; its figures go into `figures`."""
    rows, consistency, axes = [], [], []
    for name, key, p, imm, merged in merged_by_filter:
        # tracks started (a new track's first second carries most of the error), and gate misses:
        # detections outside the gate of their own robot's track, a sign of a Q or R too small
        # for these measurements (tracks.py, step 6)
        counts = [sum(merged["tracks_started"]), sum(merged["gate_misses"])]
        rows += [[label] + r + counts for r in error_rows(name, "plkf", merged, figures, key)]
        parts = consistency_rows(name, merged)
        consistency += [[label] + r for r in parts]
        along = {row[1]: dict(zip(NEES_FIELDS, row[2:])) for row in consistency_rows(name, merged, AXIS_NEES_PARTS)}
        axes.append([label, name] + [f"{a['average']:.3g} [{a['track_ci_low']:.3g}, {a['track_ci_high']:.3g}]"
                                     for a in along.values()])
        figures[key] = {"sigma_p2": p.sigma_p2, "sigma_v2": p.sigma_v2, "sigma_mu2": p.sigma_mu2,
                        "sigma_omega2": p.sigma_omega2, "sigma_el2": p.sigma_el2,
                        "bias_sigma_mu2": p.bias_sigma_mu2, "bias_sigma_el2": p.bias_sigma_el2,
                        "bias_sigma_omega2": p.bias_sigma_omega2, "bias_time_s": p.bias_time_s,
                        "bias_consider": p.bias_consider,
                        "nees": {row[1]: dict(zip(NEES_FIELDS, row[2:])) for row in parts},
                        "nees_axes": along,
                        "tracks_started": counts[0], "gate_misses": counts[1],
                        "gate_miss_restarts": sum(merged["gate_miss_restarts"]),
                        "rejections": sum(merged["rejections"]),
                        "imm": None if imm is None else {"switch_rate_hz": imm.switch_rate_hz,
                                                         "modes": [vars(m) for m in imm.modes]}}
    merged = merged_by_filter[0][4]
    rows += [[label] + r + ["-", "-"] for r in error_rows("bearing-only KF", "bo", merged, figures, "bo")]
    rows += [[label] + r + ["-", "-"] for r in error_rows("raw triangulation", "raw", merged, figures, "raw",
                                                          converged=False)]
    return rows, consistency, axes


def fitted_r_filters(paper: PLKFParams, imm: IMMParams | None, fit: dict, tune_source: dict, range_m: float,
                     figures: dict) -> list:
    """The filters whose measurement model is fitted to a source's own errors (fit:
    measurement_figures of its tuning episodes `tune_source`, {seed: steps}), as (name, figure
    key, params, imm) rows; the switch-rate and R-scale tunings' steps go into `figures`.  Q is
    the paper's throughout."""
    fitted = white_r(paper, fit)
    out = [(f"PLKF (paper Q, R fitted: sigma_mu^2 {fitted.sigma_mu2:.3g}, sigma_omega^2 {fitted.sigma_omega2:.3g})",
            "plkf_fitted_r", fitted, None)]
    if imm is None:
        return out
    modes = f"PLKF-IMM ({len(imm.modes)} modes"
    # The IMM's modes have little position noise and average many frames: it needs an R that
    # fits the detector's errors, and one that counts their correlation in time.
    out.append((f"{modes}, R fitted)", "plkf_imm_fitted_r", fitted, imm))
    correlated = frame_correlated_r(paper, fit)
    out.append((f"{modes}, R fitted, frame-correlated: sigma_mu^2 {correlated.sigma_mu2:.3g}, sigma_omega^2 "
                f"{correlated.sigma_omega2:.3g})", "plkf_imm_correlated_r", correlated, imm))
    # The same, but the vertical gets the elevation errors' variance over the IMM's memory:
    # their 2-s means persist more than a lag-1 model says (issue 6 notes).
    el2 = fit["elevation_error_long_run_variance_rad2"]
    if np.isfinite(el2) and el2 > 0:
        vertical = replace(correlated, sigma_el2=el2).validate()
        out.append((f"{modes}, R frame-correlated, vertical from {LONG_RUN_WINDOW_S:g}-s error means: sigma_el^2 "
                    f"{el2:.3g})", "plkf_imm_vertical_r", vertical, imm))
    if not has_bias_fit(fit):
        return out
    # The errors' slowly varying part as bias states of the filter (plkf: Gauss-Markov, fitted
    # to the errors' lag moments by noise_fit.gauss_markov_fit), R for the rest
    biased = bias_model_r(paper, fit)
    out.append((f"{modes}, R the rest (lag-1 correlated) + bias states: bias sigma_mu^2 "
                f"{biased.bias_sigma_mu2:.3g}, sigma_el^2 {biased.bias_sigma_el2:.3g}, sigma_omega^2 "
                f"{biased.bias_sigma_omega2:.3g}, tau {biased.bias_time_s:.2g} s)", "plkf_imm_bias_states",
                biased, imm))
    # the same bias model as consider states (Schmidt-Kalman): covariance carried, estimate
    # held at 0, so that the bias cannot take the neighbour's motion
    considered = replace(biased, bias_consider=True)
    out.append((f"{modes}, R the rest + bias considered (Schmidt), the same levels)", "plkf_imm_bias_considered",
                considered, imm))
    # The IMM's velocity is cautious at the default switch rate (group I's flocking robots
    # keep a share in the jump mode): the rate tuned on the tuning episodes for a planar NEES
    # of 4, as the tuned Q's scale is
    seeds = list(tune_source)
    rate, rate_tried = tune_switch_rate(considered, imm, tune_source, range_m)
    figures["switch_rate_tuning"] = {"seeds": seeds, "rate_hz": rate, "search_end": bisection_end(rate_tried, 4),
                                     "tried": bisection_figures(rate_tried, "rate_hz", "planar_anees")}
    out.append((f"{modes}, the same bias considered, switch rate tuned: {rate:.3g} Hz"
                f"{search_end_suffix(rate_tried, 4, 'rate')})",
                "plkf_imm_bias_considered_tuned_rate", considered, replace(imm, switch_rate_hz=rate)))
    # Its position NEES stays above 3 even on the episodes R was fitted on: every
    # measurement-error variance scaled there for a position NEES of 3, then the switch rate
    # bisected again for a planar NEES of 4
    r_scale, r_tried = tune_r_scale(considered, imm, tune_source, range_m)
    scaled = scaled_r(considered, r_scale)
    rate_r, rate_r_tried = tune_switch_rate(scaled, imm, tune_source, range_m)
    figures["r_scale_tuning"] = {"seeds": seeds, "scale": r_scale, "search_end": bisection_end(r_tried, 3),
                                 "tried": bisection_figures(r_tried, "scale", "position_anees"), "rate_hz": rate_r,
                                 "rate_search_end": bisection_end(rate_r_tried, 4),
                                 "rate_tried": bisection_figures(rate_r_tried, "rate_hz", "planar_anees")}
    out.append((f"{modes}, the same bias considered, its measurement variances x {r_scale:.3g}"
                f"{search_end_suffix(r_tried, 3, 'scale')} and switch rate {rate_r:.3g} Hz"
                f"{search_end_suffix(rate_r_tried, 4, 'rate')} tuned)", "plkf_imm_bias_considered_tuned_r", scaled,
                replace(imm, switch_rate_hz=rate_r)))
    return out


def run(args) -> int:
    require_range("--mc-runs", args.mc_runs, 0)
    if args.mc_runs == 1:
        raise ConfigError("--mc-runs", 1, "0 (off) or at least 2 runs to average over")
    paper = PLKFParams(sigma_p2=args.sigma_p2, sigma_v2=args.sigma_v2).validate()
    delays_s = camera_delays(args.camera_delays_ms)
    cameras = [("synthetic", lambda seed: SyntheticCamera(paper, delays_s))]
    if args.detector != "none":
        model = Path(args.detector)
        if not model.is_file():
            raise InputError(model, None, "no such detector model (--detector): expected a detector.onnx made by "
                             "`cbc detector train --out DIR`, or --detector none to leave the detector rows out")
        from cbc_perception.detector_cli import OnnxDetector
        height_weight = args.field_angle_height_weight
        if height_weight is None:
            height_weight = OnnxDetector(model).height_weight
        require_range("--field-angle-height-weight", height_weight, 0.0, 1.0)
        cameras.append(("detector", lambda seed: DetectorCamera(model, seed, delays_s=delays_s,
                                                                  height_weight=height_weight)))
    t0 = time.monotonic()
    seeds = [args.seed + e for e in range(args.episodes)]
    filters = [("PLKF (paper Q)", "plkf", paper, None)]
    imm = IMMParams() if args.imm else None
    tuned = None
    if args.tune:
        # tuned on synthetic detections of other episodes: the filter's own noise model
        tune_seeds = [args.seed + 1000 + e for e in range(args.tune_episodes)]
        tune_records = {s: record_episode(s, args.duration, SyntheticCamera(paper, delays_s), args.range)
                        for s in tune_seeds}
        scale, tried = tune_q_scale(paper, tune_records, args.range)
        tuned = scaled_q(paper, scale)
        filters.append((f"PLKF (tuned Q, x{scale:.3g})", "plkf_tuned", tuned, None))
    if imm is not None:
        filters.append((f"PLKF-IMM ({len(imm.modes)} modes)", "plkf_imm", paper, imm))
    rows, consistency, axis_rows, measured, by_seam, figures, plotted, monte_carlo = [], [], [], [], [], {}, {}, []
    for label, camera in cameras:
        records = {s: record_episode(s, args.duration, camera(s), args.range) for s in seeds}
        source_filters, fit = list(filters), None
        if label != "synthetic" and args.tune:
            # R's two noise levels measured on this source's own tuning episodes, Q the paper's
            tune_source = {s: record_episode(s, args.duration, camera(s), args.range) for s in tune_seeds}
            fit = measurement_figures(list(tune_source.values()))
            source_filters += fitted_r_filters(paper, imm, fit, tune_source, args.range,
                                               figures.setdefault(label, {}))
        rows_to_run = [(name, key, p, mm, dict(params=p, baselines=(key == "plkf"), imm=mm))
                       for name, key, p, mm in source_filters]
        if delays_s is not None:
            # the same measurements, every detection taken at its frame's stamp (as before the
            # per-camera stamps): what the capture ages are worth
            rows_to_run.append(("PLKF (paper Q), no capture stamps", "plkf_no_capture_stamps", paper, None,
                                dict(params=paper, baselines=False, tracker_options={"capture_stamps": False})))
        pooled = simulate_all(records, args.range, [setting for *_, setting in rows_to_run])
        runs = [(name, key, p, mm, merged) for (name, key, p, mm, _), merged in zip(rows_to_run, pooled)]
        fig = figures if label == "synthetic" else figures.setdefault(label, {})
        if fit is not None:
            fig["fitted_r_measurements"] = fit             # the tuning episodes' measurements R was fitted to
        r, c, a = source_figures(label, runs, fig)
        rows += r
        consistency += c
        axis_rows += a
        if label == "synthetic" and args.mc_runs:
            mc_runs = monte_carlo_episodes(args.seed + MONTE_CARLO_SEED_OFFSET, args.mc_runs, args.duration, paper,
                                           args.range, delays_s)
            for name, key, p, mm in filters:
                mc = fig[key]["monte_carlo_nees"] = monte_carlo_nees(p, mc_runs, args.range, imm=mm)
                for by_pairs in mc.values():
                    for f in by_pairs.values():
                        monte_carlo.append([name, f["part"], f["pairs"], f["dof"], f["runs"], f["cells"], f["average"],
                                            f["band_low"], f["band_high"], f["share_in_band"], f["share_below"],
                                            f["share_above"]])
        m = fig["measurements"] = measurement_figures(list(records.values()))
        measured.append([label, m["boxes"], m["false_box_share"], m["second_boxes"], m["recall"],
                         1e3 * m["bearing_error_rms_rad"] / np.sqrt(2)]
                        + [1e3 * m[f"{part}_error_{what}_rad"] for part in ("azimuth", "elevation", "field_angle")
                           for what in ("mean", "std")]
                        + [m[f"{part}_error_lag1_autocorrelation"] for part in ("azimuth", "elevation", "field_angle")]
                        + [m["n"]])
        for kind, f in m.get("by_seam", {}).items():
            by_seam.append([label, kind, f["n"]] + [1e3 * f[f"{part}_error_{what}_rad"] for part in
                                                    ("azimuth", "field_angle") for what in ("mean", "std")])
        plotted[label] = runs[0][4]
    seconds = time.monotonic() - t0
    figures.update({"episodes": args.episodes, "duration_s": args.duration, "seconds": seconds, "jobs": args.jobs,
                    "camera_delays_s": None if delays_s is None else delays_s.tolist(),
                    "detector_model": None if args.detector == "none" else str(args.detector),
                    "detector_height_weight": None if args.detector == "none" else height_weight,
                    "goal": {"pos_mean_m": GOAL_MEAN_M, "pos_std_m": GOAL_STD_M}})
    if tuned is not None:
        figures["tuning"] = {"seeds": tune_seeds, "scale": scale,
                             "tried": bisection_figures(tried, "scale", "planar_anees")}
    plot(results_dir("bench_plkf", args.results), plotted)
    k = len(plotted["synthetic"]["plkf_nees"])
    notes = (f"{args.episodes} episodes x {args.duration:.0f} s of two_groups at 30 Hz "
             f"(seeds {seeds[0]}..{seeds[-1]}), every robot observing its neighbours within {args.range} m; "
             f"{figures['plkf']['tracks_started']} PLKF tracks started on the synthetic detections ('gate misses': "
             f"detections outside the gate of their own robot's coasting track, which took them, "
             f"cbc_estimation.tracks step 6); computed in {seconds:.0f} s "
             f"({jobs_note(args.jobs)}). Measurements: 'synthetic' = every "
             f"visible neighbour (line of sight free) at the "
             f"PLKF's noise model; 'detector' = every robot's four cameras rendered as sim_node renders them "
             f"(noise std 2), stitched and run through {args.detector}, boxes turned into bearings and field "
             f"angles as detector_node does (no attention: every detection goes to the tracker), each box scored "
             f"against the robot whose visible pixels best match it (false boxes measure no error); its 'R fitted' filters take "
             f"sigma_mu^2 and sigma_omega^2 from the detector's errors on the tuning episodes' seeds ('frame-correlated': "
             f"their long-run variance, sigma^2 (1 + rho) / (1 - rho) with rho their lag-1 autocorrelation, bias included; "
             f"'bias states': a Gauss-Markov bias fitted to the errors' lag moments over {BIAS_FIT_MAX_LAG_S:g} s and "
             f"estimated by the filter, R from the rest, its variance times (1 + rho) / (1 - rho) with rho its lag-1 "
             f"autocorrelation; 'bias considered': the same bias as consider "
             f"states, Schmidt-Kalman, its covariance carried and its estimate held at 0). "
             f"Goal: mean position error <= {GOAL_MEAN_M} m with std <= {GOAL_STD_M} m, and the average NEES inside "
             f"its 95% band (here over {k} synthetic samples per filter). Paper Q: sigma_p^2 {paper.sigma_p2:g} "
             f"m^2/s, sigma_v^2 {paper.sigma_v2:g} m^2/s^3.")
    if delays_s is not None:
        notes += (f" Free-running cameras: camera k's frame captured {', '.join(f'{1e3 * d:.3g}' for d in delays_s)} "
                  f"ms before each step (the world drawn as it was then, linear between the steps); a synthetic "
                  f"detection carries its camera's age, a detector box the mean of its two sides' cameras' ages as "
                  f"detector_node stamps it; the measurements table measures each against the truth at its capture; "
                  f"'no capture stamps': the paper-Q PLKF with every detection taken at its frame's stamp.")
    if tuned is not None:
        notes += (f" Tuned Q: x{scale:.3g} of the paper's (sigma_p^2 {tuned.sigma_p2:.3g}, sigma_v^2 "
                  f"{tuned.sigma_v2:.3g}), bisected on {len(tune_seeds)} other episodes (seeds "
                  f"{tune_seeds[0]}..{tune_seeds[-1]}, synthetic detections) for an average planar NEES of 4.")
    notes += (f" The PLKF's R assumes a bearing error of {1e3 * np.sqrt(paper.sigma_mu2):.3g} mrad per axis and a "
              f"field-angle error of {1e3 * np.sqrt(paper.sigma_omega2):.3g} mrad (the paper's sigma_mu^2, "
              f"sigma_omega^2); the measurements table gives what each source really has.")
    if imm is not None:
        notes += (" PLKF-IMM: the paper's R, one PLKF per motion mode (sigma_p^2, sigma_v^2: "
                  + ", ".join(f"{m.name} {m.sigma_p2:g}, {m.sigma_v2:g}" for m in imm.modes)
                  + f"), modes left at {imm.switch_rate_hz:g}/s (cbc_estimation.imm).")
    if monte_carlo:
        first = args.seed + MONTE_CARLO_SEED_OFFSET
        notes += (f" Monte Carlo NEES: {args.mc_runs} independent synthetic episodes (seeds {first}.."
                  f"{first + args.mc_runs - 1}: each its own truth and noise, the robots in the same roles); per "
                  f"(observer, neighbour, step) the NEES averaged over the runs, against the 95% band of "
                  f"chi^2(m dof) / m: a consistent filter has about 95% of these cells in band (cells seen in fewer "
                  f"than 90% of the runs left out); by pairs: both robots in group I (flocking), both in group II "
                  f"(random walkers), or one of each.")
    tables = [("Errors within 3 m", ERROR_TABLE_COLUMNS, rows),
              ("PLKF consistency (NEES)", CONSISTENCY_TABLE_COLUMNS, consistency),
              ("PLKF consistency along single axes: average NEES [track-clustered 95% interval]", AXIS_TABLE_COLUMNS,
               axis_rows)]
    if monte_carlo:
        tables.append(("PLKF consistency, Monte Carlo over independent episodes (synthetic; Bar-Shalom's test)",
                       ["filter", "part", "pairs", "dof", "runs", "cells", "average", "95% band low", "95% band high",
                        "share of cells in band", "below", "above"], monte_carlo))
    write_results("bench_plkf", "cbc bench plkf: neighbour estimation from synthetic and detector measurements",
                  tables + [
                   ("Measurements of the neighbours within 3 m", ["measurements", "boxes", "false-box share",
                                                                   "second boxes on a robot", "recall of visible", "bearing error per axis (mrad)",
                                                                   "azimuth bias (mrad)", "azimuth std (mrad)",
                                                                   "elevation bias (mrad)", "elevation std (mrad)",
                                                                   "field-angle bias (mrad)", "field-angle std (mrad)",
                                                                   "azimuth lag-1 corr.", "elevation lag-1 corr.",
                                                                   "field-angle lag-1 corr.", "n"], measured)]
                  + ([("Detector measurements by where the box lies against the seams of two cameras",
                       ["measurements", "boxes", "n", "azimuth bias (mrad)", "azimuth std (mrad)",
                        "field-angle bias (mrad)", "field-angle std (mrad)"], by_seam)] if by_seam else []),
                  figures, args.results, notes)
    return 0


def plot(out, by_source: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    bins = np.linspace(0, 0.5, 60)
    for source, merged in by_source.items():
        style = "-" if source == "synthetic" else ":"
        for key, label in (("plkf_pos", "PLKF"), ("bo_pos", "bearing-only KF"), ("raw_pos", "raw triangulation")):
            if merged[key]:
                ax.hist(np.clip(merged[key], 0, 0.5), bins=bins, histtype="step", density=True, ls=style,
                        label=f"{label} ({source})")
    ax.axvline(GOAL_MEAN_M, color="k", ls="--", label="goal mean 0.078 m")
    ax.set_xlabel("position error (m), neighbours within 3 m")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "position_error.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench plkf", __doc__)
    p.set_defaults(func=with_jobs(run))
    p.add_argument("--episodes", type=int, default=4, help="simulated episodes")
    p.add_argument("--duration", type=float, default=40.0, help="episode length, s of sim time")
    p.add_argument("--range", type=float, default=3.0, help="detection range, m")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--sigma-p2", dest="sigma_p2", type=float, default=PLKFParams.sigma_p2,
                   help="PLKF position process noise density, m^2/s (default: the paper's)")
    p.add_argument("--sigma-v2", dest="sigma_v2", type=float, default=PLKFParams.sigma_v2,
                   help="PLKF velocity process noise density, m^2/s^3 (default: the paper's)")
    p.add_argument("--no-tune", dest="tune", action="store_false",
                   help="skip the run with Q tuned for a planar NEES of 4 (the paper's Q only)")
    p.add_argument("--tune-episodes", type=int, default=2, help="episodes (other seeds) the Q scale is tuned on")
    p.add_argument("--mc-runs", dest="mc_runs", type=int, default=20,
                   help="Monte Carlo NEES test: independent synthetic episodes (seeds from --seed + 2000; 0 = off)")
    p.add_argument("--no-imm", dest="imm", action="store_false",
                   help="skip the PLKF-IMM rows (cbc_estimation.imm, its default modes)")
    p.add_argument("--detector", default="models/detector_cpu.onnx",
                   help="detector ONNX model for the detector-measurement rows (default: the committed cpu model, "
                        "relative to the repository root); none = synthetic measurements only")
    p.add_argument("--field-angle-height-weight", dest="field_angle_height_weight", type=float, default=None,
                   help="detector rows: weight of a whole box's height in its field angle, 0-1 (0 = its width "
                        "alone; default: the model's calibration, as detector_node)")
    p.add_argument("--camera-delays-ms", dest="camera_delays_ms", type=cli_util.delay_list, default=None,
                   help="free-running cameras: each camera's frames captured this long before the step, ms, one per "
                        "camera or one for all (e.g. 25,16.67,8.33,0, as config/free_running_cameras.yaml); adds a "
                        "paper-Q PLKF row without the capture stamps; default: every camera at the step")
    add_jobs_option(p)
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)


def camera_delays(delays_ms: list | None) -> np.ndarray | None:
    """--camera-delays-ms in s, one per camera of the cpu rig (None: every camera at the step)."""
    from cbc_sim.camera import load_rig
    return checked_camera_delays(delays_ms, len(load_rig(None, "cpu").cameras), SIM_DT_S,
                                 "--camera-delays-ms", "ms")
