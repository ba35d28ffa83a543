"""`cbc demo` while the full CBC pipeline is being built: the longest chain that exists.

It records an expert bag of the two_groups scenario, writes a small flocking
dataset with the known interaction graphs, renders every robot's camera views,
and says what it ran and where the results are.
"""

from __future__ import annotations

import time

from . import cli_util
from .results import results_dir


def run(args) -> int:
    from .dataset import DatasetSpec, load_split, write_dataset
    from .params import SimParams
    from .record import record_expert_bag
    out = results_dir(f"demo_{time.strftime('%Y%m%d_%H%M%S')}", args.results)
    stages = []
    t0 = time.monotonic()
    params = SimParams()
    params.scenario.name = "two_groups"
    bag = record_expert_bag(out / "expert_two_groups", params.validate(), duration_s=20.0, seed=args.seed,
                            frame_rate_hz=5.0)
    stages.append(("record expert bag (two_groups, 20 s, frames at 5 Hz)", time.monotonic() - t0, bag))
    t1 = time.monotonic()
    data_dir = out / "flocking_dataset"
    write_dataset(data_dir, SimParams().validate(), DatasetSpec(sims=500, steps=50, seed=args.seed))
    test = load_split(data_dir / "test.npz")
    density = float(test.adj.mean())
    stages.append((f"flocking dataset (500 sims, 3-9 agents; test edge density {density:.3f})",
                   time.monotonic() - t1, data_dir))
    t2 = time.monotonic()
    from .cli import main as sim_main
    sim_main(["render", "--out", str(out / "frames"), "--seed", str(args.seed)])
    stages.append(("camera frames of every robot (cpu profile)", time.monotonic() - t2, out / "frames"))
    print("\ncbc demo ran (the GVAE, perception and policy stages are not built yet):")
    for name, secs, path in stages:
        print(f"  {secs:6.1f} s  {name}\n           -> {path}")
    print(f"total {time.monotonic() - t0:.1f} s; results in {out}")
    return 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc demo", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
