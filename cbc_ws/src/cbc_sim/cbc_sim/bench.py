"""`cbc bench sim`: simulator throughput (expert simulations per second) and renderer speed.

Goal (issue 3): 50,000 simulations of 50 steps in under 5 minutes on a 2-core
machine; the renderer at 30 Hz for 5 robots (20 frames per step) with the cpu
camera profile.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from . import cli_util
from .results import results_dir, write_results

PAPER_SIMS = 50_000
GOAL_S = 300.0


def bench_dataset(sims: int, steps: int, stride: int, workers: int) -> dict:
    from .dataset import DatasetSpec, write_dataset
    from .params import SimParams
    params = SimParams().validate()
    spec = DatasetSpec(sims=sims, steps=steps, stride=stride, seed=123)
    tmp = Path(tempfile.mkdtemp(prefix="cbc_bench_sim_"))
    try:
        t0 = time.perf_counter()
        write_dataset(tmp / "data", params, spec, workers=workers, progress=False)
        elapsed = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in (tmp / "data").glob("*.npz")) / 2**20
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rate = sims / elapsed
    return {"sims": sims, "steps": steps, "stride": stride, "workers": workers, "seconds": elapsed,
            "sims_per_s": rate, "extrapolated_50k_s": PAPER_SIMS / rate, "size_mb": size_mb}


def bench_render(profile: str, repeats: int) -> dict:
    from .camera import load_rig
    from .params import SimParams
    from .render import Renderer, RenderOptions
    from .scenarios import make_swarm
    params = SimParams()
    params.scenario.name = "two_groups"
    swarm = make_swarm(params.validate(), 1, np.random.default_rng(0))
    rig = load_rig(None, profile)
    renderer = Renderer(rig, params.robot, 0, RenderOptions(randomize=True, noise_std=2.0))
    renderer.render_swarm(swarm.pos[0], swarm.yaw[0])
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        renderer.render_swarm(swarm.pos[0], swarm.yaw[0])
        times.append(time.perf_counter() - t0)
        cmd, _ = swarm.expert_command()
        swarm.step(cmd)
    ms = np.array(times) * 1e3
    cam = rig.cameras[0]
    return {"profile": profile, "robots": swarm.n_agents, "frames_per_step": swarm.n_agents * len(rig.cameras),
            "frame_size": f"{cam.width_px}x{cam.height_px}", "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "steps_per_s": float(1e3 / np.median(ms))}


def plot(out: Path, dataset_rows: list, render_rows: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    ax[0].bar([f"{r['workers']} worker(s)" for r in dataset_rows], [r["extrapolated_50k_s"] for r in dataset_rows])
    ax[0].axhline(GOAL_S, color="r", ls="--", label="goal 300 s")
    ax[0].set_ylabel("time for 50K sims (s, extrapolated)")
    ax[0].legend()
    ax[1].bar([r["profile"] for r in render_rows], [r["steps_per_s"] for r in render_rows])
    ax[1].axhline(30, color="r", ls="--", label="30 Hz")
    ax[1].set_ylabel("swarm render steps / s (5 robots x 4 cams)")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "bench_sim.png", dpi=100)
    plt.close(fig)


def run(args) -> int:
    out = results_dir("bench_sim", args.results)
    workers = [w for w in (1, 2, os.cpu_count() or 1) if w <= (os.cpu_count() or 1)]
    dataset_rows = [bench_dataset(args.sims, args.steps, args.stride, w) for w in sorted(set(workers))]
    render_rows = [bench_render(p, args.render_repeats) for p in ("cpu", "paper")]
    plot(out, dataset_rows, render_rows)
    sections = [
        ("Expert datasets (flocking, 3-9 agents, three rules mixed, written to .npz)",
         ["sims", "steps", "stride", "workers", "seconds", "sims/s", "50K sims (s, extrapolated)", "goal (s)", "size (MB)"],
         [[r["sims"], r["steps"], r["stride"], r["workers"], r["seconds"], r["sims_per_s"],
           r["extrapolated_50k_s"], GOAL_S, r["size_mb"]] for r in dataset_rows]),
        ("Renderer (two_groups, every robot's 4 cameras per step)",
         ["profile", "robots", "frames/step", "frame", "median ms/step", "p95 ms/step", "steps/s", "goal steps/s"],
         [[r["profile"], r["robots"], r["frames_per_step"], r["frame_size"], r["median_ms"], r["p95_ms"],
           r["steps_per_s"], 30 if r["profile"] == "cpu" else "-"] for r in render_rows]),
    ]
    write_results("bench_sim", "cbc bench sim", sections, {"dataset": dataset_rows, "render": render_rows},
                  args.results)
    return 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench sim", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--sims", type=int, default=2000, help="simulations per timing (50000 = the paper's size)")
    p.add_argument("--steps", type=int, default=50, help="stored steps per simulation")
    p.add_argument("--stride", type=int, default=5, help="simulator steps per stored step")
    p.add_argument("--render-repeats", type=int, default=30, help="timed swarm renders per profile")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
