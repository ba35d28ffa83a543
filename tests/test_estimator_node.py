"""estimator_node as a real process: a recorded bag of detections becomes tracked neighbours; and
`cbc plkf fit-noise`, which fits its measurement model to such a bag, its parameters files taken by
the node."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from conftest import (REPO, estimator_replay, frames_and_odometry, neighbour_tuples, play_bag_into_nodes,
                      play_bag_through)

from cbc_estimation.plkf import PLKFParams
from cbc_estimation.synthetic import noisy_detection
from cbc_sim.bag import BagWriter
from cbc_sim.graphs import vision_graph
from cbc_sim.kinematics import rotate, wrap_angle
from cbc_sim.params import SimParams
from cbc_sim.ros_convert import detection_array_msg, odometry_msg, stamp_to_ns, swarm_state_msg
from cbc_sim.scenarios import make_swarm

OBSERVER = 1


def write_detection_bag(path, seconds=4.0, bad_every=25, ground_truth_every=0, azimuth_bias_rad=0.0,
                        false_every=0, visible_only=False, odometry=True, repeat_every=0, odometry_late_ns=0,
                        quiet_frames=0):
    """Robot OBSERVER's odometry and `selected` detections of its neighbours within 3 m at the
    PLKF's noise model (every bad_every-th frame one bad field angle), 30 Hz; returns {stamp:
    true relative positions}.  For cbc plkf fit-noise: ground_truth_every > 0 writes
    /swarm/ground_truth every that many frames, azimuth_bias_rad turns every bearing, false_every
    adds a box on no robot every that many frames, visible_only leaves out robots hidden behind
    nearer ones (the set fit-noise labels), odometry=False leaves the odometry out, repeat_every
    writes every that many frames' detections twice (as sim_node's lockstep re-sends a frame),
    odometry_late_ns > 0 plays each odometry message that long after its frame (its stamp is the
    frame's: a node busy when both came in may take the frame first), the first quiet_frames
    frames have no detection (a message lost while a subscription comes up then changes nothing)."""
    sim = SimParams()
    sim.scenario.name = "two_groups"
    swarm = make_swarm(sim.validate(), 1, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    truth = {}
    cmd = np.zeros(3)
    with BagWriter(path) as bag:
        for k in range(int(seconds * 30)):
            t_ns = int(round(k * sim.dt_s * 1e9))
            pos, yaw = swarm.pos[0], swarm.yaw[0]
            seen = vision_graph(swarm.pos, swarm.mask, 3.0, sim.robot.diameter_m)[0][OBSERVER]
            others = [j for j in range(swarm.n_agents) if j != OBSERVER and np.linalg.norm(pos[j] - pos[OBSERVER]) < 3.0
                      and (seen[j] or not visible_only)]
            rel = [np.r_[rotate(pos[j] - pos[OBSERVER], -yaw[OBSERVER]), -0.075] for j in others]
            dets = [noisy_detection(p, PLKFParams(), rng) for p in rel] if k >= quiet_frames else []
            bearings = np.array([np.r_[rotate(g[:2], azimuth_bias_rad), g[2]] for g, _ in dets]).reshape(-1, 3)
            thetas = np.array([th for _, th in dets])
            if k % bad_every == 0 and len(thetas):
                thetas[0] = -0.1                     # a bad measurement: must be rejected
            if false_every and k % false_every == 0:
                # a box where no robot is: the azimuth farthest from every other robot's
                azimuths = [np.arctan2(*rotate(pos[j] - pos[OBSERVER], -yaw[OBSERVER])[::-1])
                            for j in range(swarm.n_agents) if j != OBSERVER]
                grid = np.linspace(-np.pi, np.pi, 360, endpoint=False)
                az = grid[np.argmax([min(abs(wrap_angle(a - b)) for b in azimuths) for a in grid])]
                bearings = np.vstack([bearings, [np.cos(az), np.sin(az), 0.0]])
                thetas = np.r_[thetas, 0.1]
            truth[t_ns] = rel
            if ground_truth_every and k % ground_truth_every == 0:
                bag.write_msg("/swarm/ground_truth", t_ns,
                              swarm_state_msg(t_ns, np.arange(swarm.n_agents), pos, yaw, swarm.vel[0],
                                              np.zeros(swarm.n_agents), swarm.group[0], None))
            if odometry:
                bag.write_msg(f"/robot_{OBSERVER}/odom", t_ns + odometry_late_ns,
                              odometry_msg(t_ns, f"robot_{OBSERVER}/base_link", pos[OBSERVER], yaw[OBSERVER], cmd))
            for _ in range(2 if repeat_every and k % repeat_every == repeat_every - 1 else 1):
                bag.write_msg(f"/robot_{OBSERVER}/selected", t_ns,
                              detection_array_msg(t_ns, f"robot_{OBSERVER}/base_link", np.zeros((len(thetas), 4)),
                                                  np.ones(len(thetas)), bearings, thetas, np.ones(len(thetas))))
            c, _ = swarm.expert_command()
            swarm.step(c)
            # odometry as sim_node publishes it: the commanded velocity, the yaw rate measured (disturbance included)
            cmd = np.r_[c[0, OBSERVER, :2], swarm.yaw_rate[0, OBSERVER]]
    return truth


def play_through_estimator(ros_processes, tmp_path, params: dict) -> tuple:
    """Play tmp_path/detections (write_detection_bag) into a real estimator_node with `params`;
    (the stopped estimator process, its recorded NeighborArray messages in order)."""
    return play_bag_through(ros_processes, tmp_path / "detections", "cbc_estimation", "estimator_node", params,
                            ["-r", f"__ns:=/robot_{OBSERVER}"], f"/robot_{OBSERVER}/neighbors", tmp_path / "neighbors")


def play_through_estimators(ros_processes, tmp_path, cases: dict) -> dict:
    """Play tmp_path/detections into one real estimator_node per case {name: params}, all at once
    (node estimator_<name>, output neighbors_<name>): {name: (stopped process, its messages)}."""
    ns = f"/robot_{OBSERVER}"
    nodes = [("cbc_estimation", "estimator_node", params,
              ["-r", f"__ns:={ns}", "-r", f"__node:=estimator_{name}", "-r", f"neighbors:=neighbors_{name}"])
             for name, params in cases.items()]
    procs, got = play_bag_into_nodes(ros_processes, tmp_path / "detections", nodes,
                                     [f"{ns}/neighbors_{name}" for name in cases], tmp_path / "neighbors")
    return {name: (proc, got[f"{ns}/neighbors_{name}"]) for name, proc in zip(cases, procs)}


# Odometry and detections come on two topics, so a frame may be handled before its odometry
# (unless lockstep:=true): its yaw rate is then a frame late.  The IMM's small Q needs that error in sigma_yaw2 (about
# twice the heading disturbance's 0.09 rad^2/s); without it, it restarted tracks every few frames.
# The third case runs the IMM with measurement-bias states (cbc_estimation.plkf; levels of the
# order cbc bench plkf fits to the detector), as consider states (Schmidt-Kalman): a 9-D state
# inside, the same 6x6 covariance out.
BIAS_STATES = {"bias_sigma_mu2": 1.6e-6, "bias_sigma_el2": 1.4e-6, "bias_sigma_omega2": 4.8e-6, "bias_time_s": 5.7,
               "bias_consider": True}
FILTERS = {"plkf": {"motion_model": "plkf", "sigma_yaw2": 0.0}, "imm": {"motion_model": "imm", "sigma_yaw2": 0.18},
           "imm_bias_states": {"motion_model": "imm", "sigma_yaw2": 0.18, **BIAS_STATES}}


def test_estimator_node_tracks_neighbours_from_a_bag_with_each_filter(ros_processes, tmp_path):
    # three estimator nodes, one per filter, fed by one playback of the bag
    truth = write_detection_bag(tmp_path / "detections")
    for name, (est, msgs) in play_through_estimators(ros_processes, tmp_path, FILTERS).items():
        assert "rejected" in est.output() and "field angle -0.1 rad is not positive" in est.output(), name
        assert len(msgs) >= 0.9 * len(truth), (name, len(msgs))
        errors = []
        for m in msgs:
            rel = truth.get(stamp_to_ns(m.header.stamp))
            if rel is None or not rel:
                continue
            for n in m.neighbors:
                p = np.array([n.position.x, n.position.y, n.position.z])
                errors.append(min(np.linalg.norm(p - r) for r in rel))
                assert len(n.covariance) == 36 and n.time_since_update_s >= 0
        assert errors and np.median(errors) < 0.08, (name, np.median(errors) if errors else None)
        ids = {n.track_id for m in msgs[-30:] for n in m.neighbors}
        assert len(ids) <= 4, (name, ids)     # stable ids: the observer sees at most 4 robots


def test_in_lockstep_a_frame_that_comes_before_its_odometry_waits_for_it(ros_processes, tmp_path):
    from cbc_estimation.estimator_parameters import estimator_settings
    from cbc_sim.bag import open_bag
    # every odometry message 15 ms of bag time (30 ms at the player's half speed) after its frame
    # (after 10 frames without detections: the tracker's state cannot depend on whether a node
    # missed the bag's first messages while its subscriptions came up; once one did, 2026-12-24)
    write_detection_bag(tmp_path / "detections", seconds=1.5, odometry_late_ns=15_000_000, quiet_frames=10)
    reader = open_bag(tmp_path / "detections")
    frames, odometry = frames_and_odometry(reader, f"/robot_{OBSERVER}")
    reader.close()
    settings = estimator_settings({})
    own, previous = estimator_replay(frames, odometry, settings), estimator_replay(frames, odometry, settings, 1)
    assert own != previous          # the robot turns and speeds up: which odometry matters

    runs = play_through_estimators(ros_processes, tmp_path, {"held": {"lockstep": True}, "free": {"lockstep": False}})
    published = {}
    for name, (est, msgs) in runs.items():
        assert f"lockstep {name == 'held'}" in est.output(), est.output()[-2000:]
        published[name] = {stamp_to_ns(m.header.stamp): neighbour_tuples(m) for m in msgs}
    held, free = published["held"], published["free"]
    assert len(held) >= 0.9 * len(frames) and all(held[t] == own[t] for t in held), \
        [t for t in held if held[t] != own[t]][:5]
    # Without lockstep the frame is taken at once, with the odometry before its own: the race
    # that this bag provokes is real, and lockstep is what removes it.
    assert len(free) >= 0.9 * len(frames) and all(free[t] == previous[t] for t in free)


def test_a_repeated_frame_gets_the_same_neighbours_and_no_second_update(ros_processes, tmp_path):
    write_detection_bag(tmp_path / "detections", seconds=2.0, repeat_every=10)
    est, msgs = play_through_estimator(ros_processes, tmp_path, {})
    assert "repeated frame(s) answered with their neighbours again" in est.output(), est.output()[-2000:]
    by_stamp = {}
    for m in msgs:
        by_stamp.setdefault(stamp_to_ns(m.header.stamp), []).append(m)
    repeated = [ms for ms in by_stamp.values() if len(ms) == 2]
    assert len(repeated) >= 3, {k: len(v) for k, v in by_stamp.items()}
    for first, again in repeated:
        # a second update with the same detections would shrink the covariance
        assert [(n.track_id, list(n.covariance), n.position.x) for n in first.neighbors] == \
               [(n.track_id, list(n.covariance), n.position.x) for n in again.neighbors]
    assert any(first.neighbors for first, _ in repeated)


SPIN_RADPS = 1.5
SPIN_AGES_NS = np.array([24_000_000, 12_000_000, 0])
SPIN_WORLD = [np.array([1.2, 0.3]), np.array([-0.4, 1.5]), np.array([-0.9, -1.4])]
SPIN_FRAME_NS = 33_333_333


def spin_body(world_xy: np.ndarray, t_ns: int) -> np.ndarray:
    """A standing robot's centre in the spinning observer's body frame at t_ns."""
    return np.r_[rotate(world_xy, -SPIN_RADPS * t_ns * 1e-9), -0.075]


def write_spinning_bag(path, frames: int = 90, ground_truth: bool = False, sigma_omega2: float = 1e-4) -> dict:
    """Free-running cameras: the observer spins on the spot at 1.5 rad/s with three robots
    standing around it, each seen by a camera whose frame is 24, 12 or 0 ms older than the
    panorama's newest; each detection's own header stamp says when (as detector_node writes
    it), and every 25th frame one more detection claims a stamp after its frame's (bad: it must
    be rejected); field angles with variance sigma_omega2 (rad^2).  Returns {frame stamp: the
    robots' true relative positions}."""
    rng = np.random.default_rng(7)
    truth = {}
    with BagWriter(path) as bag:
        for k in range(frames):
            t_ns = 100_000_000 + k * SPIN_FRAME_NS
            capture_ns = t_ns - SPIN_AGES_NS
            noise = PLKFParams(sigma_omega2=sigma_omega2)
            dets = [noisy_detection(spin_body(w, c), noise, rng) for w, c in zip(SPIN_WORLD, capture_ns)]
            bearings, thetas = np.array([g for g, _ in dets]), np.array([th for _, th in dets])
            if k % 25 == 24:
                bearings, thetas = np.vstack([bearings, bearings[:1]]), np.r_[thetas, thetas[0]]
                capture_ns = np.r_[capture_ns, t_ns + 5_000_000]
            truth[t_ns] = [spin_body(w, t_ns) for w in SPIN_WORLD]
            yaw = SPIN_RADPS * t_ns * 1e-9
            if ground_truth:      # robot 1 observes robots 0, 2 and 3
                pos = np.array([SPIN_WORLD[0], [0.0, 0.0], SPIN_WORLD[1], SPIN_WORLD[2]])
                bag.write_msg("/swarm/ground_truth", t_ns,
                              swarm_state_msg(t_ns, np.arange(4), pos, np.array([0.0, yaw, 0.0, 0.0]), np.zeros((4, 2)),
                                              np.array([0.0, SPIN_RADPS, 0.0, 0.0]), np.zeros(4, int), None))
            bag.write_msg(f"/robot_{OBSERVER}/odom", t_ns, odometry_msg(t_ns, f"robot_{OBSERVER}/base_link", np.zeros(2),
                                                                      yaw, np.array([0, 0, SPIN_RADPS])))
            bag.write_msg(f"/robot_{OBSERVER}/selected", t_ns,
                          detection_array_msg(t_ns, f"robot_{OBSERVER}/base_link", np.zeros((len(thetas), 4)),
                                              np.ones(len(thetas)), bearings, thetas, np.ones(len(thetas)),
                                              capture_stamps_ns=capture_ns))
    return truth


def test_each_detection_is_taken_at_its_own_camera_stamp(ros_processes, tmp_path):
    """write_spinning_bag through the node: it must turn each bearing by the rotation since its
    capture; reading every detection at the frame's stamp would turn the first two robots by 36
    and 18 mrad."""
    truth = write_spinning_bag(tmp_path / "detections")
    est, msgs = play_through_estimator(ros_processes, tmp_path, {})
    assert "capture age -0.005 s" in est.output(), est.output()[-2000:]
    azimuth_errors = [[] for _ in SPIN_WORLD]
    for m in msgs:
        t_ns = stamp_to_ns(m.header.stamp)
        if t_ns - 100_000_000 < 30 * SPIN_FRAME_NS:        # the first second: tracks converging
            continue
        for n in m.neighbors:
            r = min(range(len(SPIN_WORLD)), key=lambda j: np.hypot(n.position.x - truth[t_ns][j][0],
                                                                   n.position.y - truth[t_ns][j][1]))
            q = truth[t_ns][r]
            azimuth_errors[r].append(wrap_angle(np.arctan2(n.position.y, n.position.x) - np.arctan2(q[1], q[0])))
    assert all(len(e) >= 40 for e in azimuth_errors), [len(e) for e in azimuth_errors]
    bias_mrad = [1000 * abs(np.mean(e)) for e in azimuth_errors]
    assert max(bias_mrad) < 3.0, bias_mrad      # measured: 0.27, 0.10, 0.02 mrad; 36.3, 18.1, 0.02 with no ages


def test_estimator_node_refuses_bad_motion_parameters(ros_processes):
    bad_model = ros_processes("cbc_estimation", "estimator_node", {"motion_model": "kalman"})
    assert bad_model.wait(timeout=30) == 2
    assert "motion_model" in bad_model.output() and "plkf | imm" in bad_model.output()
    uneven = ros_processes("cbc_estimation", "estimator_node", {"motion_model": "imm", "imm_sigma_p2": [1e-6],
                                                               "imm_sigma_v2": [1e-5, 5e-3]})
    assert uneven.wait(timeout=30) == 2
    assert "imm_sigma_p2" in uneven.output() and "one pair per motion mode" in uneven.output()
    no_time = ros_processes("cbc_estimation", "estimator_node", {"bias_sigma_mu2": 1e-6, "bias_time_s": 0.0})
    assert no_time.wait(timeout=30) == 2
    assert "bias_time_s" in no_time.output()


def fit_noise(tmp_path, *args):
    return subprocess.run(["cbc", "plkf", "fit-noise", "--results", str(tmp_path / "results"), *args],
                          capture_output=True, text=True, timeout=120)


def test_fit_noise_recovers_the_measurement_model_of_a_bag(ros_processes, tmp_path):
    """Detections at the paper's noise (1 mrad bearing per axis, 10 mrad field angle) with a 3 mrad
    azimuth bias, a bad field angle every 25 frames and a false box every 10: fit-noise measures
    each level and counts each kind of box, and estimator_node starts with the parameters file it
    writes.  The truth is at every frame: this simulator's heading disturbance turns a robot by
    55 mrad (std) from one step to the next, which no interpolation between steps recovers."""
    write_detection_bag(tmp_path / "bag", seconds=8.0, ground_truth_every=1, azimuth_bias_rad=3e-3,
                        false_every=10, visible_only=True)
    proc = fit_noise(tmp_path, "--bag", str(tmp_path / "bag"), "--topic", "selected", "--tune-switch-rate")
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "results" / "noise_fit"
    figures = json.loads((out / "noise_fit.json").read_text())["figures"]
    counts, errors = figures["counts"], figures["errors"]
    frames = 8 * 30
    assert counts["frames"] == frames and counts["frames_without_truth"] == 0
    assert counts["rejected"] == len(range(0, frames, 25)) and counts["unmatched"] == len(range(0, frames, 10))
    assert counts["observers"] == [OBSERVER] and counts["recall"] > 0.95
    assert errors["azimuth_error_mean_rad"] == pytest.approx(3e-3, abs=2e-4)
    assert errors["azimuth_error_std_rad"] == pytest.approx(1e-3, rel=0.15)
    assert abs(errors["elevation_error_mean_rad"]) < 2e-4
    assert errors["elevation_error_std_rad"] == pytest.approx(1e-3, rel=0.15)
    assert errors["field_angle_error_std_rad"] == pytest.approx(1e-2, rel=0.15)
    assert abs(errors["azimuth_error_lag1_autocorrelation"]) < 0.15
    white = figures["models"]["white"]
    assert white["sigma_omega2"] == pytest.approx(1e-4, rel=0.3)
    assert white["sigma_mu2"] == pytest.approx((1e-6 + 9e-6 + 1e-6) / 2, rel=0.3)   # the bias counts
    assert {p.name for p in out.glob("estimator_*.yaml")} == {f"estimator_{name}.yaml" for name in (
        "white", "frame_correlated", "bias_considered", "bias_considered_imm")}
    # the switch rate bisected on the bag's replay (7 steps in [0.05, 2] Hz), written with the IMM
    tuning = figures["switch_rate_tuning"]
    assert len(tuning["tried"]) == 7 and 0.05 < tuning["rate_hz"] < 2.0
    est = ros_processes("cbc_estimation", "estimator_node",
                        ros_args=["--params-file", str(REPO / "config" / "launch" / "estimator.yaml"),
                                  "--params-file", str(out / "estimator_white.yaml")])
    est.wait_for_output("measurement model:", timeout_s=60)
    assert f"sigma_mu2 {white['sigma_mu2']:.4g}," in est.output()
    assert f"sigma_omega2 {white['sigma_omega2']:.4g} rad^2; no bias states" in est.output()
    imm = ros_processes("cbc_estimation", "estimator_node",
                        ros_args=["--params-file", str(REPO / "config" / "launch" / "estimator.yaml"),
                                  "--params-file", str(out / "estimator_bias_considered_imm.yaml")])
    imm.wait_for_output("measurement model:", timeout_s=60)
    assert "motion model imm" in imm.output() and "(considered)" in imm.output()


def test_fit_noise_names_what_a_bag_lacks_and_writes_nothing(tmp_path):
    write_detection_bag(tmp_path / "no_truth", seconds=1.0)
    missing = fit_noise(tmp_path, "--bag", str(tmp_path / "no_truth"), "--topic", "selected")
    assert missing.returncode == 2 and "/swarm/ground_truth" in missing.stderr and "missing" in missing.stderr
    write_detection_bag(tmp_path / "short", seconds=0.2, ground_truth_every=1)
    other_topic = fit_noise(tmp_path, "--bag", str(tmp_path / "short"))            # default topic: detections
    assert other_topic.returncode == 2 and "/robot_<i>/detections" in other_topic.stderr
    assert f"/robot_{OBSERVER}/selected" in other_topic.stderr                       # what the bag has instead
    # the truth every third frame, 0.1 s apart: the two frames between are skipped beyond a 0.05-s
    # gap (the default), which leaves too few to fit, and interpolated within a 0.11-s one
    write_detection_bag(tmp_path / "sparse", seconds=1.0, ground_truth_every=3)
    sparse = fit_noise(tmp_path, "--bag", str(tmp_path / "sparse"), "--topic", "selected")
    assert sparse.returncode == 2 and "'frames_without_truth': 20," in sparse.stderr
    loose = fit_noise(tmp_path / "loose", "--bag", str(tmp_path / "sparse"), "--topic", "selected",
                      "--max-truth-gap", "0.11")
    assert loose.returncode == 0, loose.stderr
    counts = json.loads((tmp_path / "loose" / "results" / "noise_fit" / "noise_fit.json").read_text())["figures"]["counts"]
    assert counts["frames"] == 30 and counts["frames_without_truth"] == 2          # 28, 29: after the last truth
    too_few = fit_noise(tmp_path, "--bag", str(tmp_path / "short"), "--topic", "selected")
    assert too_few.returncode == 2 and "expected at least 30" in too_few.stderr
    not_a_bag = fit_noise(tmp_path, "--bag", str(tmp_path / "nothing_here"))
    assert not_a_bag.returncode == 2 and "nothing_here" in not_a_bag.stderr and "bag not found" in not_a_bag.stderr
    bad_gate = fit_noise(tmp_path, "--bag", str(tmp_path / "short"), "--gate-widths", "0")
    assert bad_gate.returncode == 2 and "--gate-widths" in bad_gate.stderr
    write_detection_bag(tmp_path / "no_odom", seconds=3.0, ground_truth_every=1, odometry=False)
    no_odom = fit_noise(tmp_path, "--bag", str(tmp_path / "no_odom"), "--topic", "selected", "--tune-switch-rate")
    assert no_odom.returncode == 2 and f"/robot_{OBSERVER}/odom" in no_odom.stderr, no_odom.stderr
    assert not (tmp_path / "results" / "noise_fit" / "noise_fit.json").exists()
    assert not list((tmp_path / "results").glob("**/*.yaml"))


def parameters_file(path, **values):
    path.write_text("/**:\n  ros__parameters:\n" + "".join(f"    {k}: {v!r}\n" for k, v in values.items()))
    return path


def test_replay_scores_each_parameters_file_on_a_bag(tmp_path):
    """The bag's detections at the PLKF's own noise model (the paper's R), replayed with that R
    and with one 100 times larger: the first's position NEES holds its 3 degrees of freedom
    roughly, the second's falls far below (a covariance too large), both track within 5 cm."""
    write_detection_bag(tmp_path / "bag", seconds=8.0, ground_truth_every=1, visible_only=True)
    own = parameters_file(tmp_path / "own.yaml", sigma_mu2=1e-6, sigma_omega2=1e-4)
    loose = parameters_file(tmp_path / "loose.yaml", sigma_mu2=1e-4, sigma_omega2=1e-2)
    proc = subprocess.run(["cbc", "plkf", "replay", "--bag", str(tmp_path / "bag"), "--topic", "selected",
                           "--filter", f"own={own}", "--filter", f"loose={own},{loose}",
                           "--results", str(tmp_path / "results")], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    figures = json.loads((tmp_path / "results" / "plkf_replay" / "plkf_replay.json").read_text())["figures"]
    nees = {name: figures[f"filter_{name}"]["nees"]["position (3-D)"]["average"] for name in ("own", "loose")}
    assert 2.0 < nees["own"] < 4.5, nees
    assert nees["loose"] < nees["own"] / 5, nees
    for name in ("own", "loose"):
        assert figures[f"filter_{name}_converged"]["pos_median_m"] < 0.05
        assert 0 < figures[f"filter_{name}_converged_full_view"]["n"] <= figures[f"filter_{name}_converged"]["n"]
    assert figures["filters"]["loose"]["files"] == [str(own), str(loose)]
    assert figures["counts"]["observers"] == [OBSERVER] and figures["counts"]["recall"] > 0.95


def test_replay_and_fit_noise_take_each_detection_at_its_own_camera_stamp(tmp_path):
    """The replay runs the tracker as the node does, capture ages included: write_spinning_bag
    with field angles 10 times finer than the paper's, so that the bearings' error shows in the
    position's; and fit-noise measures the bearings' errors against the truth at their capture."""
    write_spinning_bag(tmp_path / "bag", frames=150, ground_truth=True, sigma_omega2=1e-6)
    fine = parameters_file(tmp_path / "fine.yaml", sigma_omega2=1e-6)
    at_frame = parameters_file(tmp_path / "at_frame.yaml", capture_stamps=False)
    proc = subprocess.run(["cbc", "plkf", "replay", "--bag", str(tmp_path / "bag"), "--topic", "selected",
                           "--filter", f"fine={fine}", "--filter", f"at_frame_stamp={fine},{at_frame}",
                           "--results", str(tmp_path / "results")],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    figures = json.loads((tmp_path / "results" / "plkf_replay" / "plkf_replay.json").read_text())["figures"]
    # measured: 0.005 m; 0.029 m with every detection read at its frame's stamp (capture_stamps false)
    assert figures["filter_fine_converged"]["pos_median_m"] < 0.015
    assert figures["filter_at_frame_stamp_converged"]["pos_median_m"] > 0.02
    # fit-noise labels each bearing turned to its frame's stamp, as the tracker takes it, and
    # measures it against the truth at its capture
    fit = fit_noise(tmp_path, "--bag", str(tmp_path / "bag"), "--topic", "selected")
    assert fit.returncode == 0, fit.stderr
    errors = json.loads((tmp_path / "results" / "noise_fit" / "noise_fit.json").read_text())["figures"]["errors"]
    assert abs(errors["azimuth_error_mean_rad"]) < 5e-4, errors       # 18 mrad on average when read at the stamp
    assert errors["azimuth_error_std_rad"] == pytest.approx(1e-3, rel=0.2), errors


def test_replay_needs_the_observers_odometry(tmp_path):
    write_detection_bag(tmp_path / "bag", seconds=1.0, ground_truth_every=1, odometry=False)
    proc = subprocess.run(["cbc", "plkf", "replay", "--bag", str(tmp_path / "bag"), "--topic", "selected",
                           "--results", str(tmp_path / "results")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and f"/robot_{OBSERVER}/odom" in proc.stderr, proc.stderr
    bad = subprocess.run(["cbc", "plkf", "replay", "--bag", str(tmp_path / "bag"), "--filter", "nameless"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "NAME=FILE" in bad.stderr
    assert not (tmp_path / "results").exists()
