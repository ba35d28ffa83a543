"""`cbc sim ...`: expert datasets, recorded bags and rendered frames from the simulator."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import numpy as np

from . import cli_util
from .errors import ConfigError
from .params import ScenarioParams, SimParams, parse_agent_range


def sim_params(args) -> SimParams:
    """SimParams from the options every simulator command shares."""
    p = SimParams(dt_s=1.0 / args.rate_hz)
    p.scenario.name = args.scenario
    if args.scenario == "two_groups":
        lo, hi = parse_agent_range(args.agents or "5")
        if lo != hi or not 3 <= lo <= 5:
            raise ConfigError("agents", args.agents, "3, 4 or 5 for two_groups (group I of 3 + 0-2 walkers)")
        p.scenario.two_groups_walkers = lo - 3
    else:
        p.scenario.min_agents, p.scenario.max_agents = parse_agent_range(args.agents or "3-9")
    p.scenario.area_m = args.area
    if args.rules is not None:
        if args.scenario == "two_groups":
            raise ConfigError("--rules", ",".join(args.rules), "no --rules for two_groups (its graph is its groups)")
        p.scenario.rules = args.rules
    p.graph.radius_m = args.radius
    p.graph.k_nearest = args.k
    p.graph.detection_range_m = args.detection_range
    p.robot.max_speed_mps = args.max_speed
    p.expert.spacing_m = args.spacing
    return p.validate()


def add_world_options(p) -> None:
    p.add_argument("--scenario", default="flocking", help="flocking | two_groups")
    p.add_argument("--agents", default=None, help="agents per simulation, N or lo-hi "
                   "(default: flocking 3-9, two_groups 5; two_groups takes 3-5)")
    p.add_argument("--area", type=float, default=ScenarioParams.area_m,
                   help="flocking: side of the square the agents start in, m")
    p.add_argument("--rules", type=cli_util.rule_list, default=None,
                   help="flocking: graph rules, comma-separated, drawn evenly per simulation "
                        "(default range,knn,vision)")
    p.add_argument("--rate-hz", type=float, default=30.0, help="integration rate, Hz")
    p.add_argument("--radius", type=float, default=1.6, help="range rule radius, m")
    p.add_argument("--k", type=int, default=2, help="K of the K-nearest rule")
    p.add_argument("--detection-range", type=float, default=3.0, help="vision rule range, m")
    p.add_argument("--max-speed", type=float, default=0.2, help="robot speed limit, m/s")
    p.add_argument("--spacing", type=float, default=0.8, help="desired spacing k of the flocking law, m")
    p.add_argument("--seed", type=int, default=0, help="random seed")


def cmd_dataset(args) -> int:
    from .dataset import DatasetSpec, write_dataset
    params = sim_params(args)
    spec = DatasetSpec(sims=args.sims, steps=args.steps, stride=args.stride, seed=args.seed,
                       push_std_mps=args.push_std, push_time_s=args.push_time)
    spec.validate()
    if args.workers < 1:
        raise ConfigError("--workers", args.workers, "an integer >= 1")
    command = "cbc sim " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2 else ""
    sizes = write_dataset(Path(args.out), params, spec, workers=args.workers, overwrite=args.overwrite,
                          progress=not args.quiet, command=command)
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v} sims" for k, v in sizes.items()) +
          f"; {spec.steps} steps of {params.dt_s * spec.stride:.3f} s")
    return 0


def cmd_record(args) -> int:
    from .record import record_expert_bag
    params = sim_params(args)
    path = record_expert_bag(Path(args.out), params, duration_s=args.duration, seed=args.seed,
                             profile=args.profile, frame_rate_hz=args.frame_rate, noise_std=args.noise,
                             randomize=args.randomize, overwrite=args.overwrite, progress=not args.quiet,
                             push_std_mps=args.push_std, push_time_s=args.push_time,
                             camera_delays_ms=args.camera_delays_ms)
    print(f"wrote {path}")
    return 0


def cmd_render(args) -> int:
    """Render every robot's four views of one two_groups/flocking state to PNG files."""
    import cv2

    from .camera import load_rig
    from .render import Renderer, RenderOptions
    from .scenarios import make_swarm
    params = sim_params(args)
    swarm = make_swarm(params, 1, np.random.default_rng(args.seed))
    rig = load_rig(args.camera_file, args.profile)
    renderer = Renderer(rig, params.robot, args.seed, RenderOptions(randomize=args.randomize, noise_std=args.noise))
    n = int(swarm.mask[0].sum())
    frames, _, _ = renderer.render_swarm(swarm.pos[0, :n], swarm.yaw[0, :n])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        strip = np.concatenate(list(frames[i]), axis=1)
        cv2.imwrite(str(out / f"robot_{i}_cameras.png"), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    print(f"wrote {n} images to {out}")
    return 0


def build_parser():
    p = cli_util.parser("cbc sim", __doc__)
    sub = cli_util.subparsers(p)
    d = cli_util.add_command(sub, "dataset", cmd_dataset,
                             "write DIR/{train,val,test}.npz of expert trajectories (format: README, 'Dataset format')")
    add_world_options(d)
    d.add_argument("--out", required=True, help="output directory (refused if it exists, unless --overwrite)")
    d.add_argument("--sims", type=int, default=5000, help="number of simulations S")
    d.add_argument("--steps", type=int, default=50, help="stored steps T per simulation")
    d.add_argument("--stride", type=int, default=5, help="simulator steps per stored step")
    d.add_argument("--push-std", type=float, default=0.0,
                   help="followers pushed by a random velocity disturbance of this std, m/s (positions only; "
                        "vel and action stay the expert's command): shows the expert recovering; 0 = off")
    d.add_argument("--push-time", type=float, default=1.0, help="correlation time of the push, s")
    d.add_argument("--workers", type=int, default=1, help="worker processes (output is identical for any number)")
    d.add_argument("--overwrite", action="store_true", help="replace an existing output")
    d.add_argument("--quiet", action="store_true", help="no progress bar")

    r = cli_util.add_command(sub, "record", cmd_record,
                             "record the expert swarm into a rosbag2 MCAP bag (frames, odom, ground truth, expert commands)")
    add_world_options(r)
    r.set_defaults(scenario="two_groups")
    r.add_argument("--out", required=True, help="bag directory (refused if it exists, unless --overwrite)")
    r.add_argument("--duration", type=float, default=60.0, help="sim time to record, s")
    r.add_argument("--frame-rate", type=float, default=5.0, help="camera frames per second of sim time "
                   "(0 = no frames); state topics are written every step")
    r.add_argument("--profile", default="cpu", help="camera profile: cpu | paper")
    r.add_argument("--noise", type=float, default=0.0, help="pixel noise std, 0-255 units")
    r.add_argument("--randomize", action="store_true", help="randomise colours, textures and lighting")
    r.add_argument("--push-std", type=float, default=0.0,
                   help="followers pushed off their commanded motion by this std, m/s (as for cbc sim dataset; "
                        "attention labels then show them out of place); 0 = off")
    r.add_argument("--push-time", type=float, default=1.0, help="correlation time of the push, s")
    r.add_argument("--camera-delays-ms", dest="camera_delays_ms", type=cli_util.delay_list, default=None,
                   help="free-running cameras: each camera's frames captured this long before the step, ms, "
                        "comma-separated, one per camera or one for all (e.g. 25,16.7,8.3,0); default: together")
    r.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    v = cli_util.add_command(sub, "render", cmd_render, "render every robot's four camera views of one state to PNG")
    add_world_options(v)
    v.set_defaults(scenario="two_groups")
    v.add_argument("--out", required=True, help="output directory for PNG files")
    v.add_argument("--profile", default="cpu", help="camera profile: cpu | paper")
    v.add_argument("--camera-file", default=None, help="camera YAML (default: cbc_sim config/cameras.yaml)")
    v.add_argument("--noise", type=float, default=0.0, help="pixel noise std, 0-255 units")
    v.add_argument("--randomize", action="store_true", help="randomise colours, textures and lighting")
    return p


def main(argv: list | None = None) -> int:
    return cli_util.run(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
