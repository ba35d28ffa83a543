"""`cbc launch`: bring up the simulator and every robot's five nodes (there is no ros2 launch here).

    cbc launch --robots 3 --scenario two_groups --mode cloned --duration 20
    cbc launch --robot-id 1 --camera-file my_rig.yaml          # robot mode: one robot, no sim

Each node is its own OS process by default, started from the colcon install tree
(`install/<pkg>/lib/<pkg>/<exe>`, what `ros2 run` starts) under namespace robot_<i>
with parameters from config/launch/<node>.yaml (plus common.yaml: `/**` values such as
use_sim_time), the files of `--params NODE=FILE` on top (a fitted estimator noise model from
`cbc plkf fit-noise`, say) and a few per-run overrides.  --single-process runs one process per
robot with all five nodes in one executor (robot_stack).  Logs go to a new run folder,
one file per process.  SIGINT/SIGTERM stop everything: SIGINT to every process group,
SIGKILL to what is left after 5 s (named on stdout, its Python stacks first dumped into
its log by SIGUSR1; with CBC_LAUNCH_GDB=1 and gdb on PATH, its native stacks too: see
native_stacks).  A node that dies is reported with the tail of its
log and restarted up to --max-restarts times; then the launch stops with exit code 1.
The launch ends when sim_node reaches --duration (exit 0).

Mode `expert`: the robots move with the expert (for recording); no robot nodes.
Mode `cloned`: followers are driven by controller_node through the full perception
chain (stitcher -> detector -> attention -> estimator -> controller).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from cbc_sim import cli_util
from cbc_sim.errors import ConfigError, read_parameters_file

from .cloning import SELECTIONS

REPO = Path(os.environ.get("CBC_ROOT", Path(__file__).resolve().parents[4]))
CONFIG = REPO / "config" / "launch"
MODELS = REPO / "models"
ROBOT_NODES = (("cbc_perception", "stitcher_node", "stitcher"), ("cbc_perception", "detector_node", "detector"),
               ("cbc_perception", "attention_node", "attention"), ("cbc_estimation", "estimator_node", "estimator"),
               ("cbc_policy", "controller_node", "controller"))


def install_dir() -> Path:
    return REPO / "cbc_ws" / "install"


def executable(pkg: str, exe: str) -> Path:
    path = install_dir() / pkg / "lib" / pkg / exe
    if not path.exists():
        raise ConfigError("workspace", str(path), "a built workspace: run `make setup`")
    return path


def default_models(profile: str) -> dict:
    """The committed models of a camera profile (the policy acts on metric estimates, so one
    policy serves every profile)."""
    return {"detector": MODELS / f"detector_{profile}.onnx", "attention": MODELS / f"attention_{profile}.onnx",
            "policy": MODELS / "policy_cpu.npz"}


MAKE_COMMANDS = {"detector": "cbc detector train --out RUN, then copy RUN/detector.onnx",
                 "attention": "cbc attention train --labels DIR --out RUN, then copy RUN/attention.onnx",
                 "policy": "cbc policy train --data DATA --selection gvae --out FILE"}


@dataclass
class Proc:
    name: str
    cmd: list
    log: Path
    restarts: int = 0
    popen: subprocess.Popen | None = None
    required: bool = True
    ended_ok: bool = False
    env: dict = field(default_factory=dict)     # this process's own environment variables, over the launcher's

    def start(self, env: dict) -> None:
        fh = open(self.log, "a")
        fh.write(f"\n===== start: {' '.join(self.cmd)}\n")
        for key, value in self.env.items():
            fh.write(f"===== env: {key}={value}\n")
        fh.flush()
        self.popen = subprocess.Popen(self.cmd, stdout=fh, stderr=subprocess.STDOUT, env={**env, **self.env},
                                      start_new_session=True)
        fh.close()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class LaunchPlan:
    procs: list = field(default_factory=list)
    run_dir: Path = Path(".")


def params_args(node_key: str, overrides: dict, extra_files: list = ()) -> list:
    """--ros-args of a node: common.yaml, its own config/launch/<node_key>.yaml, extra_files
    (--params) in order, then the per-run overrides."""
    args = ["--ros-args", "--params-file", str(CONFIG / "common.yaml")]
    own = CONFIG / f"{node_key}.yaml"
    if own.exists():
        args += ["--params-file", str(own)]
    for path in extra_files:
        args += ["--params-file", str(path)]
    for k, v in overrides.items():
        v = ("true" if v else "false") if isinstance(v, bool) else v
        args += ["-p", f"{k}:={v}"]
    return args


def extra_params_files(specs: list) -> dict:
    """{node key: [parameters file, ...]} of --params NODE=FILE, each file checked to be one."""
    nodes = ("sim",) + tuple(key for _, _, key in ROBOT_NODES)
    out = {}
    for spec in specs:
        node, sep, file = spec.partition("=")
        if not sep or node not in nodes or not file:
            raise ConfigError("--params", spec, f"NODE=FILE with NODE one of {', '.join(nodes)}")
        path = Path(file).resolve()
        read_parameters_file(path)
        out.setdefault(node, []).append(path)
    return out


def new_run_dir(base: Path | None) -> Path:
    base = Path(base) if base else REPO / "runs"
    base.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d_%H%M%S")
    for k in range(1000):
        d = base / (f"launch_{stamp}" + (f"_{k}" if k else ""))
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise ConfigError("--run-dir", str(base), "a folder where a new run folder can be made")


def robots_driven(scenario: str, robots: int) -> list:
    """Robots whose controller drives them in cloned mode: the followers."""
    if scenario == "two_groups":
        return [1, 2]
    return list(range(1, robots))


def check_model_profiles(models: dict, profile: str) -> None:
    """The detector and attention nets must be made for the camera profile the nodes use."""
    from cbc_perception.onnx_runtime import OnnxModel
    for key in ("detector", "attention"):
        made_for = OnnxModel(models[key]).meta.get("profile")
        if made_for != profile:
            make = {"detector": f"cbc detector train --profile {profile} --out RUN",
                    "attention": f"cbc attention train --profile {profile} --labels DIR --out RUN"}[key]
            raise ConfigError(f"--{key}", str(models[key]), f"a {key} made for the '{profile}' profile (this one is "
                              f"for '{made_for}'); make one with `{make}`")


def selection_params(selection: str) -> dict:
    """Node parameters that make the chain select neighbours as `selection` does.

    gvae, truth: the attention net selects (its model says which graph it imitates);
    vision: every detection (attention threshold 0); range, knn: every detection, then
    the controller keeps the estimates within the range or the K nearest (the
    simulator's rules and radii)."""
    from cbc_sim.params import GraphParams
    graph = GraphParams()
    if selection in ("gvae", "truth"):
        return {}
    rule = {"vision": "all", "range": "range", "knn": "knn"}[selection]
    return {"attention": {"threshold": 0.0},
            "controller": {"neighbor_rule": rule, "range_m": graph.radius_m, "k_nearest": graph.k_nearest}}


STOPPED_EXIT = 130      # a simulation stopped by SIGINT/SIGTERM before its duration (as shells report it)


def processes_on_domain(domain: str, command: str) -> list[int]:
    """PIDs of this machine's running processes on ROS domain `domain` (their ROS_DOMAIN_ID,
    unset = 0) whose command line (arguments joined by spaces) matches the regular expression
    `command`; read from /proc, [] where it cannot be read."""
    import re
    pattern, pids = re.compile(command), []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            argv = (proc / "cmdline").read_bytes().rstrip(b"\0").decode(errors="replace").split("\0")
            if not pattern.search(" ".join(argv)):
                continue
            env = dict(v.split(b"=", 1) for v in (proc / "environ").read_bytes().split(b"\0") if b"=" in v)
        except OSError:
            continue                        # gone meanwhile, or another user's
        if (env.get(b"ROS_DOMAIN_ID") or b"0").decode() == domain:
            pids.append(int(proc.name))
    return sorted(pids)


def simulators_on_domain(domain: str) -> list[int]:
    """Running sim_node processes on `domain`: their topics are the ones a new simulation would
    publish, so the two would corrupt each other without an error."""
    return processes_on_domain(domain, r"/sim_node( |$)")


def plan(args) -> LaunchPlan:
    if args.scenario not in ("two_groups", "flocking"):
        raise ConfigError("--scenario", args.scenario, "two_groups or flocking")
    if args.profile not in ("cpu", "paper"):
        raise ConfigError("--profile", args.profile, "cpu or paper")
    if args.mode not in ("expert", "cloned"):
        raise ConfigError("--mode", args.mode, "expert or cloned")
    if args.selection not in SELECTIONS:
        raise ConfigError("--selection", args.selection, " | ".join(SELECTIONS))
    if args.scenario == "two_groups" and not 3 <= args.robots <= 5:
        raise ConfigError("--robots", args.robots, "3-5 for two_groups (group I of 3 + 0-2 walkers)")
    if args.scenario == "flocking" and not 2 <= args.robots <= 64:
        raise ConfigError("--robots", args.robots, "2-64 for flocking")
    if args.scenario == "two_groups" and (args.rules is not None or args.area is not None):
        raise ConfigError("--rules" if args.rules is not None else "--area", args.rules or args.area,
                          "flocking (two_groups has its own graph and start)")
    if args.area is not None and not args.area > 0:
        raise ConfigError("--area", args.area, "a side > 0 m")
    models = default_models(args.profile)
    for key in ("detector", "attention", "policy"):
        if getattr(args, key):
            models[key] = Path(getattr(args, key))
    robot_mode = args.robot_id is not None
    driven = [args.robot_id] if robot_mode else (robots_driven(args.scenario, args.robots) if args.mode == "cloned" else [])
    if driven:
        missing = [f"{k}: {p} (make it with: {MAKE_COMMANDS[k]})" for k, p in models.items() if not p.is_file()]
        if missing:
            raise ConfigError("models", "; ".join(missing), "existing model files")
        from .policy import load_policy
        load_policy(models["policy"])          # refuse a broken policy before anything starts
        check_model_profiles(models, args.profile)
    if not robot_mode:
        domain = os.environ.get("ROS_DOMAIN_ID") or "0"
        others = simulators_on_domain(domain)
        if others:
            raise ConfigError("ROS_DOMAIN_ID", domain, f"a ROS domain no other simulation runs on (sim_node pid "
                              f"{others[0]} runs on {domain}, and two simulations on one domain mix their /clock, "
                              "ground truth and robot topics): export ROS_DOMAIN_ID=N with another N in 0-101")
    extra = extra_params_files(args.params)
    render = args.mode == "cloned" or args.record is not None
    if not robot_mode and render:
        from cbc_sim.camera import load_rig
        sim_rig = load_rig(args.camera_file or None, args.profile)      # a bad file stops here, before any folder
    run_dir = new_run_dir(args.run_dir)
    (run_dir / "logs").mkdir()
    lp = LaunchPlan(run_dir=run_dir)
    camera = {"camera_profile": args.profile}
    if args.camera_file:
        camera["camera_file"] = args.camera_file
    if not robot_mode:
        sim_over = {"scenario": args.scenario, "robots": args.robots, "seed": args.seed, "duration_s": args.duration,
                    "mode": "closed_loop" if args.mode == "cloned" else "expert", "lockstep": args.lockstep,
                    "use_sim_time": False, "render": render, **camera}
        if args.rules is not None:
            sim_over["rules"] = list(args.rules)
        if args.area is not None:
            sim_over["area_m"] = float(args.area)
        # Its frames of a step leave at once: a shared-memory segment of its own holds them (dds_profile).
        from cbc_sim.dds_profile import sim_profile_env
        sim_env = sim_profile_env(sim_rig, args.robots, run_dir, os.environ) if render else {}
        lp.procs.append(Proc("sim", [str(executable("cbc_sim", "sim_node"))] + params_args("sim", sim_over,
                                                                                          extra.get("sim", [])),
                             run_dir / "logs" / "sim.log", env=sim_env))
        if args.record:
            rec_over = {"out": str(Path(args.record).resolve()), "use_sim_time": True}
            record_topics = "[" + ",".join(f"'{t.strip()}'" for t in args.record_topics.split(",") if t.strip()) + "]"
            lp.procs.append(Proc("recorder", [str(executable("cbc_sim", "recorder_node"))] +
                                 params_args("recorder", rec_over) + ["-p", f"topics:={record_topics}"],
                                 run_dir / "logs" / "recorder.log", required=False))
    per_node = {"detector": {"model": str(models["detector"]), **camera}, "attention": {"model": str(models["attention"])},
                "stitcher": {**camera, "lockstep": args.lockstep}, "estimator": {"lockstep": args.lockstep},
                "controller": {"policy_file": str(models["policy"]), "lockstep": args.lockstep}}
    for key, values in selection_params(args.selection).items():
        per_node[key].update(values)
    if robot_mode:
        for over in per_node.values():
            over["use_sim_time"] = False
    for i in driven:
        ns = ["-r", f"__ns:=/robot_{i}"]
        if args.single_process:
            cmd = [str(executable("cbc_policy", "robot_stack")), "--ros-args", "--params-file", str(CONFIG / "common.yaml")]
            for _, _, key in ROBOT_NODES:
                cmd += ["--params-file", str(CONFIG / f"{key}.yaml")]
            for _, _, key in ROBOT_NODES:
                for path in extra.get(key, []):
                    cmd += ["--params-file", str(path)]
            cmd += ["--params-file", str(write_node_params(run_dir / f"robot_{i}_params.yaml", i, per_node))]
            lp.procs.append(Proc(f"robot_{i}", cmd + ns, run_dir / "logs" / f"robot_{i}.log"))
        else:
            for pkg, exe, key in ROBOT_NODES:
                lp.procs.append(Proc(f"robot_{i}_{key}", [str(executable(pkg, exe))]
                                     + params_args(key, per_node[key], extra.get(key, [])) + ns,
                                     run_dir / "logs" / f"robot_{i}_{key}.log"))
    return lp


def write_node_params(path: Path, robot: int, per_node: dict) -> Path:
    """A params file with one section per node of robot `robot` (for robot_stack)."""
    import yaml
    doc = {f"/robot_{robot}/{key}": {"ros__parameters": values} for key, values in per_node.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=True))
    return path


class Launcher:
    def __init__(self, lp: LaunchPlan, max_restarts: int, sim_name: str | None = "sim") -> None:
        self.lp, self.max_restarts, self.sim_name = lp, max_restarts, sim_name
        self.stop_requested = False

    def _signal(self, signum, _frame) -> None:
        self.stop_requested = True

    def run(self) -> int:
        old = {s: signal.signal(s, self._signal) for s in (signal.SIGINT, signal.SIGTERM)}
        env = dict(os.environ)
        if env.get("CBC_LAUNCH_GDB") == "1":
            # A node's teardown watchdog would end a hung node before gdb could see its threads.
            env.setdefault("CBC_TEARDOWN_WATCHDOG_S", "0")
        try:
            # Robot nodes first, the simulator last: its startup wait then covers discovery.
            for p in sorted(self.lp.procs, key=lambda p: p.name == self.sim_name):
                p.start(env)
            print(f"launched {len(self.lp.procs)} processes; logs in {self.lp.run_dir / 'logs'}", flush=True)
            code = self.supervise(env)
        finally:
            self.shutdown()
            for s, h in old.items():
                signal.signal(s, h)
        return code

    def supervise(self, env: dict) -> int:
        while not self.stop_requested:
            time.sleep(0.2)
            for p in self.lp.procs:
                rc = p.popen.poll() if p.popen else None
                if rc is None or p.ended_ok:
                    continue
                if p.name == self.sim_name and rc == 0:
                    print("simulation reached its duration; stopping", flush=True)
                    p.ended_ok = True
                    return 0
                if not p.required and rc == 0:
                    p.ended_ok = True
                    continue
                print(f"process {p.name} exited with {rc}; last lines of {p.log}:\n{p.tail()}", flush=True)
                if p.restarts >= self.max_restarts:
                    print(f"{p.name} crashed {p.restarts + 1} times (limit {self.max_restarts} restarts); stopping",
                          flush=True)
                    return 1
                p.restarts += 1
                print(f"restarting {p.name} ({p.restarts}/{self.max_restarts})", flush=True)
                p.start(env)
        if self.sim_name is None:
            print("stop requested; shutting down", flush=True)
            return 0                # robot mode: a signal is how it ends
        # A simulation cut short is not a finished run: callers (an evaluation's next episode,
        # a script) must not take it for one.
        print("stop requested before the simulation reached its duration; shutting down", flush=True)
        return STOPPED_EXIT

    def shutdown(self, grace_s: float = 5.0) -> None:
        """SIGINT to every live process group, up to `grace_s` for them to exit, then SIGKILL.
        A process that needed the SIGKILL is named on stdout: a node that does not stop on
        SIGINT is a defect to find, not a detail to hide."""
        live = [p for p in self.lp.procs if p.popen and p.popen.poll() is None]
        t0 = time.monotonic()
        for p in live:
            try:
                os.killpg(p.popen.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        deadline = t0 + grace_s
        stuck = []
        for p in live:
            try:
                p.popen.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                stuck.append(p)
        if live:
            print(f"{len(live) - len(stuck)} of {len(live)} processes stopped on SIGINT within "
                  f"{time.monotonic() - t0:.2f} s", flush=True)
            failed = [p for p in live if p not in stuck and p.popen.returncode > 0]
            if failed:
                # Exit 1 after a stop is usually a node's teardown watchdog (node_runtime.teardown):
                # the middleware hung while the node's entities were destroyed.
                print("stopped with a non-zero exit code: " + ", ".join(
                    f"{p.name} ({p.popen.returncode}; its log: {p.log})" for p in failed), flush=True)
        if stuck:
            for p in stuck:
                try:
                    os.kill(p.popen.pid, signal.SIGUSR1)    # a CBC node dumps its stacks into its log
                except ProcessLookupError:
                    pass
            time.sleep(0.2)                                 # for the dumps to be written
            if os.environ.get("CBC_LAUNCH_GDB") == "1":
                for p in stuck:
                    print(f"native stacks of {p.name} (gdb, into {p.log}):\n{native_stacks(p.popen.pid, p.log)}",
                          flush=True)
            print(f"not stopped {grace_s:.1f} s after SIGINT, killed: {', '.join(p.name for p in stuck)} "
                  f"(their logs: {', '.join(str(p.log) for p in stuck)})", flush=True)
            # The stacks go to stdout too: where a run folder is gone (CI, a test's tmp dir), the
            # launcher's output is the only place that still says where the node hung.
            for p in stuck:
                print(f"last lines of {p.log} (its stacks at the SIGUSR1):\n{p.tail(60)}", flush=True)
        for p in self.lp.procs:
            if p.popen is None:
                continue
            try:
                os.killpg(p.popen.pid, signal.SIGKILL)      # whatever is left, children included
            except ProcessLookupError:
                pass
            try:
                p.popen.wait(2)
            except subprocess.TimeoutExpired:
                pass


def native_stacks(pid: int, log: Path, timeout_s: float = 60.0) -> str:
    """Append every thread's native stack of process `pid` (gdb batch attach) to `log`; return
    the main thread's ("Thread 1").  Why: a node that hangs inside a C extension (rclpy's
    destroy_node, 2026-12-20/21) shows only that call in its Python stacks.  Opt-in
    (CBC_LAUNCH_GDB=1) because attaching needs ptrace rights and takes 5-20 s under load."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return "(no gdb on PATH)"
    try:
        done = subprocess.run([gdb, "-p", str(pid), "-batch", "-ex", "thread apply all bt"], capture_output=True,
                              text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"(gdb did not finish within {timeout_s:g} s)"
    out = done.stdout if "Thread " in done.stdout else done.stdout + done.stderr     # why it could not attach
    with open(log, "a") as fh:
        fh.write(f"\n===== native stacks (gdb -p {pid}):\n{out}")
    threads = out.split("\nThread ")
    main = [t for t in threads if t.startswith("1 ")]
    return ("Thread " + main[0]).strip() if main else out[-4000:]


def run(args) -> int:
    lp = plan(args)
    print(f"run folder: {lp.run_dir}", flush=True)
    return Launcher(lp, args.max_restarts, None if args.robot_id is not None else "sim").run()


def build_parser():
    p = cli_util.parser("cbc launch", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--robots", type=int, default=5, help="robots in the simulation")
    p.add_argument("--scenario", default="two_groups", help="two_groups | flocking")
    p.add_argument("--rules", type=cli_util.rule_list, default=None,
                   help="flocking: the graph rules the world's rule is drawn from, comma-separated "
                        "(default range,knn,vision)")
    p.add_argument("--area", type=float, default=None, help="flocking: side of the start square, m (default 6)")
    p.add_argument("--mode", default="cloned", help="expert (sim only) | cloned (full chain on the followers)")
    p.add_argument("--selection", default="gvae", help="how the followers select neighbours: gvae | truth (the "
                   "attention net) | vision (every detection) | range | knn (hand-made, on the estimates)")
    p.add_argument("--profile", default="cpu", help="cpu | paper (camera rig and model profile)")
    p.add_argument("--duration", type=float, default=0.0, help="sim time to run, s (0 = until stopped)")
    p.add_argument("--seed", type=int, default=0, help="world seed")
    p.add_argument("--record", default=None, help="record /swarm/* and /robot_* topics into this bag")
    p.add_argument("--record-topics", dest="record_topics", default="/swarm/*,/robot_*",
                   help="comma-separated topics or shell-style patterns to record, e.g. '/robot_*/odom' (default: all of the run)")
    p.add_argument("--lockstep", action="store_true", help="sim waits for every controller each step")
    p.add_argument("--single-process", dest="single_process", action="store_true",
                   help="one process per robot with all five nodes in one executor")
    p.add_argument("--robot-id", dest="robot_id", type=int, default=None, help="robot mode: only this robot's nodes")
    p.add_argument("--camera-file", dest="camera_file", default=None, help="camera YAML (robot mode: real topics)")
    p.add_argument("--detector", default=None, help="detector.onnx (default models/detector_<profile>.onnx)")
    p.add_argument("--attention", default=None, help="attention.onnx (default models/attention_<profile>.onnx)")
    p.add_argument("--policy", default=None, help="policy .npz (default models/policy_cpu.npz, for every profile)")
    p.add_argument("--params", action="append", default=[], metavar="NODE=FILE",
                   help="one more ROS 2 parameters file for a node (sim, stitcher, detector, attention, estimator, "
                        "controller), after its config/launch/NODE.yaml, e.g. "
                        "estimator=results/noise_fit/estimator_bias_considered.yaml; repeat")
    p.add_argument("--max-restarts", dest="max_restarts", type=int, default=2, help="restarts per crashed node")
    p.add_argument("--run-dir", dest="run_dir", default=None, help="folder for run folders (default runs/)")
    return p


def main(argv=None) -> int:
    return cli_util.run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
