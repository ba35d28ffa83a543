"""`cbc bench plkf`: neighbour estimation on the simulator, PLKF against two baselines.

Episodes of the expert `two_groups` scenario at 30 Hz; every robot observes the
neighbours it can see (within the detection range, line of sight not blocked) through
synthetic detections at the PLKF's noise model (bearing std sqrt(sigma_mu^2), field
angle std sqrt(sigma_omega^2)), with its own odometry.  Methods, on the same
detections:
  PLKF                 the tracker of this package (association, births, coasting);
  bearing-only KF      an EKF on azimuth/elevation only (box size unused);
  raw triangulation    z = (l / theta) g per frame, velocity by frame differences.
Errors are taken against the true relative position (robot centre at mid-height, from
the camera) and the true relative velocity in the observer's body frame, for
neighbours within 3 m; "converged" leaves out each track's first second.  NEES is the
PLKF's normalised estimation error squared on the 6-D state and its parts, compared with
the 95% two-sided chi-square band of its average (a band that treats the samples as
independent; they are correlated in time, so it is narrower than it should be), and with
a 95% interval of that average that treats each track as one cluster of correlated
samples (cluster-robust standard error): "dof in track CI" is the consistency test that
these correlated samples support.

Process noise: the PLKF runs twice on the same detections, with the paper's Q and with
Q tuned for these robots: the paper's (sigma_p^2, sigma_v^2) times one scale, found by
bisection on other episodes (seeds + 1000) so that the average planar NEES (x, y, vx,
vy) equals its 4 degrees of freedom.  Planar, because the robots drive on the ground:
their z and vz are exactly constant, so the vz part of the NEES is near 0 for any Q.

Goal (issue 6, the paper's figure): mean position error <= 0.078 m, std <= 0.035 m.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
from scipy.stats import chi2

from cbc_sim import cli_util
from cbc_sim.graphs import vision_graph
from cbc_sim.kinematics import rotate
from cbc_sim.params import SimParams
from cbc_sim.results import results_dir, write_results
from cbc_sim.scenarios import make_swarm

from .bearing_only import BearingOnlyKF
from .plkf import PLKFParams, pseudo_measurement, yaw_rotation
from .synthetic import noisy_detection
from .tracks import Detection, Tracker

GOAL_MEAN_M, GOAL_STD_M = 0.078, 0.035
CONVERGE_S = 1.0


def relative_truth(pos, yaw, vel, i, j, center_dz):
    """True relative position (3-D, camera to centre) and velocity of j in i's body frame."""
    p = rotate(pos[j] - pos[i], -yaw[i])
    v = rotate(vel[j] - vel[i], -yaw[i])
    return np.r_[p, center_dz], np.r_[v, 0.0]


def run_episode(seed: int, duration_s: float, params: PLKFParams, detection_range_m: float,
                baselines: bool = True) -> dict:
    sim = SimParams()
    sim.scenario.name = "two_groups"
    sim.validate()
    rng = np.random.default_rng(seed)
    swarm = make_swarm(sim, 1, rng)
    n, dt = swarm.n_agents, sim.dt_s
    center_dz = sim.robot.height_m / 2 - 0.2          # robot centre relative to the camera height
    trackers = [Tracker(params, timeout_s=1.0) for _ in range(n)]
    bearing_only = [dict() for _ in range(n)]          # source -> (filter, born_s)
    raw_prev = [dict() for _ in range(n)]              # source -> (z, t)
    out = defaultdict(list)
    cmd = np.zeros((n, 3))
    for k in range(int(duration_s / dt)):
        t = k * dt
        pos, yaw = swarm.pos[0], swarm.yaw[0]
        # odometry measures the rotation that happened (heading disturbance included)
        yaw_rate = np.zeros(n) if swarm.yaw_rate is None else swarm.yaw_rate[0]
        vel = swarm.vel[0]
        seen = vision_graph(swarm.pos, swarm.mask, detection_range_m, sim.robot.diameter_m)[0]
        for i in range(n):
            sources = np.nonzero(seen[i])[0]
            truths = {j: relative_truth(pos, yaw, vel, i, j, center_dz) for j in sources}
            dets = [noisy_detection(truths[j][0], params, rng) for j in sources]
            tr = trackers[i]
            tr.set_odometry(cmd[i, :2], float(yaw_rate[i]))
            tr.step(t, [Detection(g, th) for g, th in dets])
            for track in tr.tracks:
                if track.detection_index < 0:
                    continue
                j = sources[track.detection_index]
                p_true, v_true = truths[j]
                if np.linalg.norm(p_true[:2]) > detection_range_m:
                    continue
                err = np.r_[track.filter.position - p_true, track.filter.velocity - v_true]
                conv = t - track.born_s >= CONVERGE_S
                out["plkf_pos"].append(np.linalg.norm(err[:3]))
                out["plkf_vel"].append(np.linalg.norm(err[3:5]))
                out["plkf_conv"].append(conv)
                out["plkf_track"].append((seed, i, track.track_id))
                P = track.filter.covariance
                out["plkf_nees"].append(float(err @ np.linalg.solve(P, err)))
                out["plkf_nees_pos"].append(float(err[:3] @ np.linalg.solve(P[:3, :3], err[:3])))
                out["plkf_nees_vel"].append(float(err[3:] @ np.linalg.solve(P[3:, 3:], err[3:])))
                planar = [0, 1, 3, 4]            # the robots move in the plane: z and vz are known
                out["plkf_nees_planar"].append(float(err[planar] @ np.linalg.solve(P[np.ix_(planar, planar)],
                                                                                   err[planar])))
            if not baselines:
                continue
            # bearing-only EKF, associated by the true source (an easier task than the PLKF's)
            dyaw = float(yaw_rate[i]) * dt
            bo = bearing_only[i]
            for j in list(bo):
                if j not in truths:
                    del bo[j]
            for j, (g, th) in zip(sources, dets):
                if j in bo:
                    f, born = bo[j]
                    f.predict(dt, dyaw)
                    f.update(g)
                else:
                    bo[j] = (BearingOnlyKF(g, params), t)
                f, born = bo[j]
                p_true, v_true = truths[j]
                out["bo_pos"].append(np.linalg.norm(f.position - p_true))
                out["bo_vel"].append(np.linalg.norm((f.velocity - v_true)[:2]))
                out["bo_conv"].append(t - born >= CONVERGE_S)
            # raw per-frame triangulation
            rp = raw_prev[i]
            new = {}
            for j, (g, th) in zip(sources, dets):
                z = pseudo_measurement(g, th, params.diameter_m)
                p_true, v_true = truths[j]
                out["raw_pos"].append(np.linalg.norm(z - p_true))
                if j in rp:
                    z_prev = yaw_rotation(-dyaw) @ rp[j]
                    out["raw_vel"].append(np.linalg.norm(((z - z_prev) / dt - v_true)[:2]))
                new[j] = z
            raw_prev[i] = new
        cmd_all, _ = swarm.expert_command()
        swarm.step(cmd_all)
        cmd = cmd_all[0]
    out["rejections"] = [sum(tr.rejections.total for tr in trackers)]
    out["tracks_started"] = [sum(tr.next_id for tr in trackers)]
    return out


def stats(values, mask=None) -> tuple[float, float, int]:
    a = np.asarray(values, float)
    if mask is not None:
        a = a[np.asarray(mask, bool)]
    return (float(a.mean()), float(a.std()), int(a.size)) if a.size else (float("nan"), float("nan"), 0)


def simulate(params: PLKFParams, seeds: list, duration_s: float, range_m: float, baselines: bool = True) -> dict:
    merged = defaultdict(list)
    for seed in seeds:
        for key, val in run_episode(seed, duration_s, params, range_m, baselines).items():
            merged[key] += val
    return merged


def scaled_q(params: PLKFParams, scale: float) -> PLKFParams:
    return replace(params, sigma_p2=params.sigma_p2 * scale, sigma_v2=params.sigma_v2 * scale).validate()


def tune_q_scale(params: PLKFParams, seeds: list, duration_s: float, range_m: float,
                 iterations: int = 8) -> tuple[float, list]:
    """Scale of (sigma_p^2, sigma_v^2) at which the average planar NEES is 4 (its dof).

    Bisection on log10(scale) in [-4, 0]: a larger Q makes the filter more cautious, so
    the NEES falls monotonically with the scale.  Returns (scale, [(scale, anees), ...]).
    """
    lo, hi, tried = -4.0, 0.0, []
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        anees = float(np.mean(simulate(scaled_q(params, 10 ** mid), seeds, duration_s, range_m,
                                       baselines=False)["plkf_nees_planar"]))
        tried.append((10 ** mid, anees))
        lo, hi = (lo, mid) if anees < 4.0 else (mid, hi)
    return 10 ** (0.5 * (lo + hi)), tried


def error_rows(name: str, key: str, merged: dict, figures: dict, figure_key: str) -> list:
    rows = []
    for label, mask in (("all", None), ("converged", merged[f"{key}_conv"])):
        pm, ps, cnt = stats(merged[f"{key}_pos"], mask)
        vm, vs, _ = stats(merged[f"{key}_vel"], mask)
        rows.append([name, label, pm, ps, vm, vs, cnt])
        figures[f"{figure_key}_{label}"] = {"pos_mean_m": pm, "pos_std_m": ps, "vel_mean_mps": vm, "vel_std_mps": vs,
                                            "n": cnt}
    return rows


def clustered_mean_ci(values: np.ndarray, clusters: list, z: float = 1.96) -> tuple[float, float]:
    """95% interval of the mean of `values` when samples of one cluster (one track) are
    correlated: the cluster-robust standard error sqrt(sum_c (sum_{i in c} (x_i - mean))^2) / n."""
    values = np.asarray(values, float)
    _, cluster = np.unique(np.asarray(clusters), axis=0, return_inverse=True)
    resid = np.bincount(cluster.ravel(), weights=values - values.mean())
    se = float(np.sqrt(np.sum(resid ** 2)) / len(values))
    return float(values.mean() - z * se), float(values.mean() + z * se)


def consistency_rows(name: str, merged: dict) -> list:
    conv = np.asarray(merged["plkf_conv"], bool)
    tracks = merged["plkf_track"]
    rows = []
    for key, dof, label in (("plkf_nees", 6, "state (6-D)"), ("plkf_nees_pos", 3, "position (3-D)"),
                            ("plkf_nees_vel", 3, "velocity (3-D)"), ("plkf_nees_planar", 4, "planar (x, y, vx, vy)")):
        values = np.asarray(merged[key])
        k = len(values)
        lo, hi = float(chi2.ppf(0.025, dof * k) / k), float(chi2.ppf(0.975, dof * k) / k)
        mean = float(values.mean())
        ci_lo, ci_hi = clustered_mean_ci(values, tracks)
        rows.append([name, label, mean, float(values[conv].mean()), float(np.median(values)), lo, hi, dof,
                     "yes" if lo <= mean <= hi else "no", ci_lo, ci_hi, "yes" if ci_lo <= dof <= ci_hi else "no"])
    return rows


def run(args) -> int:
    paper = PLKFParams(sigma_p2=args.sigma_p2, sigma_v2=args.sigma_v2).validate()
    t0 = time.monotonic()
    seeds = [args.seed + e for e in range(args.episodes)]
    filters = [("PLKF (paper Q)", "plkf", paper)]
    tuned = None
    if args.tune:
        tune_seeds = [args.seed + 1000 + e for e in range(args.tune_episodes)]
        scale, tried = tune_q_scale(paper, tune_seeds, args.duration, args.range)
        tuned = scaled_q(paper, scale)
        filters.append((f"PLKF (tuned Q, x{scale:.3g})", "plkf_tuned", tuned))
    runs = [(name, key, p, simulate(p, seeds, args.duration, args.range, baselines=(key == "plkf")))
            for name, key, p in filters]
    seconds = time.monotonic() - t0
    rows, figures, consistency = [], {}, []
    for name, key, p, merged in runs:
        rows += error_rows(name, "plkf", merged, figures, key)
        parts = consistency_rows(name, merged)
        consistency += parts
        figures[key] = {"sigma_p2": p.sigma_p2, "sigma_v2": p.sigma_v2,
                        "nees": {row[1]: dict(zip(["average", "average_converged", "median", "band_low", "band_high",
                                                   "dof", "in_band", "track_ci_low", "track_ci_high",
                                                   "dof_in_track_ci"], row[2:])) for row in parts},
                        "tracks_started": sum(merged["tracks_started"]), "rejections": sum(merged["rejections"])}
    merged = runs[0][3]
    rows += error_rows("bearing-only KF", "bo", merged, figures, "bo")
    pm, ps, cnt = stats(merged["raw_pos"])
    vm, vs, _ = stats(merged["raw_vel"])
    rows.append(["raw triangulation", "all", pm, ps, vm, vs, cnt])
    figures["raw"] = {"pos_mean_m": pm, "pos_std_m": ps, "vel_mean_mps": vm, "vel_std_mps": vs, "n": cnt}
    figures.update({"episodes": args.episodes, "duration_s": args.duration, "seconds": seconds,
                    "goal": {"pos_mean_m": GOAL_MEAN_M, "pos_std_m": GOAL_STD_M}})
    if tuned is not None:
        figures["tuning"] = {"seeds": tune_seeds, "scale": scale, "tried": [{"scale": a, "planar_anees": b}
                                                                           for a, b in tried]}
    plot(results_dir("bench_plkf", args.results), merged)
    k = len(merged["plkf_nees"])
    notes = (f"{args.episodes} episodes x {args.duration:.0f} s of two_groups at 30 Hz "
             f"(seeds {seeds[0]}..{seeds[-1]}), every robot observing its visible neighbours within {args.range} m; "
             f"{figures['plkf']['tracks_started']} PLKF tracks started; computed in {seconds:.0f} s. "
             f"Goal: mean position error <= {GOAL_MEAN_M} m with std <= {GOAL_STD_M} m, and the average NEES inside "
             f"its 95% band (here over {k} samples per filter). Paper Q: sigma_p^2 {paper.sigma_p2:g} m^2/s, "
             f"sigma_v^2 {paper.sigma_v2:g} m^2/s^3.")
    if tuned is not None:
        notes += (f" Tuned Q: x{scale:.3g} of the paper's (sigma_p^2 {tuned.sigma_p2:.3g}, sigma_v^2 "
                  f"{tuned.sigma_v2:.3g}), bisected on {len(tune_seeds)} other episodes (seeds "
                  f"{tune_seeds[0]}..{tune_seeds[-1]}) for an average planar NEES of 4.")
    write_results("bench_plkf", "cbc bench plkf: neighbour estimation from synthetic detections (paper noise levels)",
                  [("Errors within 3 m", ["method", "samples", "pos mean (m)", "pos std (m)", "vel mean (m/s)",
                                          "vel std (m/s)", "n"], rows),
                   ("PLKF consistency (NEES)", ["filter", "part", "average", "average (converged)", "median",
                                                "95% band low", "95% band high", "dof", "average in band",
                                                "track CI low", "track CI high", "dof in track CI"],
                    consistency)], figures, args.results, notes)
    return 0


def plot(out, merged) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    bins = np.linspace(0, 0.5, 60)
    for key, label in (("plkf_pos", "PLKF"), ("bo_pos", "bearing-only KF"), ("raw_pos", "raw triangulation")):
        ax.hist(np.clip(merged[key], 0, 0.5), bins=bins, histtype="step", density=True, label=label)
    ax.axvline(GOAL_MEAN_M, color="k", ls="--", label="goal mean 0.078 m")
    ax.set_xlabel("position error (m), neighbours within 3 m")
    ax.set_ylabel("density")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "position_error.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench plkf", __doc__)
    p.set_defaults(func=run)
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
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
