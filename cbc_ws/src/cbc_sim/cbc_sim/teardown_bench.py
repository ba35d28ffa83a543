"""`cbc bench teardown`: do nodes stop cleanly when many of them stop at once?

Each round starts `--nodes` busy_node processes together (every one publishing and subscribing
on the same `--topics` topics, as a launch's nodes do), lets them run `--run-s`, sends every one
SIGINT at the same moment (as `cbc launch` and a terminal's Ctrl-C do), and sorts each stop:

- clean: exit 0;
- watchdog: exit 1 with the teardown watchdog's "Timeout (...)!" in its log, i.e. the node hung
  in its middleware teardown and ended itself (cbc_sim.node_runtime.teardown);
- hung: still running `--grace-s` after the SIGINT, killed (its Python stacks, and with `--gdb`
  its native ones, kept in its log).  On an idle 2-core machine a clean stop of 12 nodes takes
  about 1 s (1.38 s at most in 1,800), so the 10-s grace tells a hang from a slow stop there;
  the table gives the clean stops' times to judge a loaded one.  CPU use does not tell them
  apart: one of the deadlocks busy-waits;
- failed: any other exit (its last log line in the table: a traceback's error, say).

Why: Fast DDS 2.14 (ROS 2 Jazzy's) can deadlock while a node's entities are destroyed and other
processes stop at the same time (eProsima/Fast-DDS#6502: a discovery thread removing a remote
writer waits for the event thread, which waits for the discovery mutex in its participant-
liveliness check; docs/running.md).  How often depends on how often that check runs, which the
participant lease sets (each participant checks every remote one once per lease): `--lease-s`
gives one row per lease ("profile" = the profile's own, Fast DDS's 20 s unless it sets one).
With `--gdb` (the watchdog off, gdb on PATH) a hung node's native stacks are classified
(`deadlock_pattern`).  When a Fast DDS update fixes the deadlock, the watchdog and hung
columns of every row should read 0.

The nodes run on a ROS domain of their own (cbc_sim.ros_domain) with the loopback profile
that env.sh selects.  Logs of every stop that was not clean are kept under the results folder.
Exit code 1 when a stop failed (a defect of the nodes' stop path, not of Fast DDS), else 0.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import cli_util
from .dds_profile import PROFILE_ENV_VARS, selected_profile, with_participant_lease
from .errors import ConfigError, require_range
from .node_start import default_sigint
from .results import results_dir, write_results

BENCH = "bench_teardown"
MAX_NODES = 90          # the loopback profile announces discovery to 100 participant ids
START_TIMEOUT_S = 60.0
OUTCOMES = ("clean", "watchdog", "hung", "failed")
ENTER_NODE = "import sys; from cbc_sim.node_start import node_main; sys.exit(node_main('cbc_sim.busy_node')())"


@dataclass
class Stop:
    arm: str
    round: int
    node: int
    outcome: str                  # one of OUTCOMES
    exit_code: int | None         # None: killed
    stop_s: float | None          # SIGINT to exit (None: killed)
    detail: str = ""              # failed: the log's last line; hung with --gdb: the deadlock pattern
    log: str = ""                 # kept log (every stop but a clean one)


def deadlock_pattern(native_stacks: str) -> str:
    """Which known Fast DDS 2.14 teardown deadlock gdb's stacks of a hung node show.

    "#6502": the event thread waits in PDP::check_remote_participant_liveliness while a
    discovery thread in PDP::remove{Writer,Reader}ProxyData waits in unregister_timer.
    "set_listener": the participant's destruction busy-waits in DomainParticipant::set_listener
    for a discovery callback that waits for a lock (it uses CPU all the while).  "unknown"
    otherwise."""
    threads = native_stacks.split("\nThread ")
    liveliness = any("check_remote_participant_liveliness" in t for t in threads)
    removal = any(re.search(r"PDP::remove(Writer|Reader)ProxyData", t) and "unregister_timer" in t for t in threads)
    if liveliness and removal:
        return "#6502"
    if any("set_listener" in t and re.search(r"(destroy|delete)_participant", t) for t in threads):
        return "set_listener"
    return "unknown"


def classify(exit_code: int | None, log_text: str) -> str:
    """exit_code None: the node was killed after the grace."""
    if exit_code is None:
        return "hung"
    if exit_code == 0:
        return "clean"
    if exit_code == 1 and "Timeout (" in log_text:
        return "watchdog"
    return "failed"


def run_round(arm: str, round_index: int, args, env: dict, log_dir: Path) -> list:
    """One round: start the nodes, wait until all spin, run, SIGINT all, sort each stop."""
    from .busy_node import READY_LINE
    prefix = arm.replace(" ", "_")
    logs = [log_dir / f"{prefix}_r{round_index:03d}_n{k:02d}.log" for k in range(args.nodes)]
    handles = [open(path, "w") for path in logs]
    ros_args = ["--ros-args", "-p", f"topics:={args.topics}", "-p", f"rate_hz:={float(args.rate_hz)}"]
    procs = [subprocess.Popen([sys.executable, "-c", ENTER_NODE, *ros_args], stdout=fh, stderr=subprocess.STDOUT,
                              env=env, preexec_fn=default_sigint) for fh in handles]
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and not all(READY_LINE in path.read_text(errors="replace") for path in logs):
        if any(p.poll() is not None for p in procs):
            break
        time.sleep(0.1)
    time.sleep(args.run_s)
    t_sigint = time.monotonic()
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes, stop_s = [p.poll() for p in procs], [None] * len(procs)
    while None in codes and time.monotonic() - t_sigint < args.grace_s:
        time.sleep(0.02)
        for k, p in enumerate(procs):
            if codes[k] is None and p.poll() is not None:
                codes[k], stop_s[k] = p.returncode, round(time.monotonic() - t_sigint, 3)
    details = [""] * len(procs)
    for k, p in enumerate(procs):
        if codes[k] is None:
            p.send_signal(signal.SIGUSR1)          # its Python stacks into its log
            time.sleep(0.5)
            if args.gdb:
                from cbc_policy.launcher import native_stacks
                native_stacks(p.pid, logs[k])
                details[k] = deadlock_pattern(logs[k].read_text(errors="replace"))
            p.kill()
            p.wait()
    for fh in handles:
        fh.close()
    stops = []
    for k, path in enumerate(logs):
        text = path.read_text(errors="replace")
        outcome = classify(codes[k], text)
        if outcome == "failed":
            lines = [line for line in text.splitlines() if line.strip()]
            details[k] = lines[-1][:200] if lines else "(no output)"
        if outcome == "clean":
            path.unlink()
        stops.append(Stop(arm, round_index, k, outcome, codes[k], stop_s[k], details[k],
                          "" if outcome == "clean" else path.name))
    return stops


def wilson_interval(hits: int, n: int, z: float = 1.96) -> tuple:
    """95% Wilson score interval of a proportion (sound at 0 hits, unlike the normal one)."""
    if n == 0:
        return (math.nan, math.nan)
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarise(arm: str, lease: str, stops: list, wall_s: float) -> dict:
    counts = {o: sum(s.outcome == o for s in stops) for o in OUTCOMES}
    hangs = counts["watchdog"] + counts["hung"]
    clean_s = np.array([s.stop_s for s in stops if s.outcome == "clean"], float)
    lo, hi = wilson_interval(hangs, len(stops))
    return {"arm": arm, "lease": lease, "stops": len(stops), **counts, "hang_rate": hangs / max(len(stops), 1),
            "hang_rate_95": [lo, hi],
            "clean_stop_median_s": float(np.median(clean_s)) if clean_s.size else math.nan,
            "clean_stop_p95_s": float(np.percentile(clean_s, 95)) if clean_s.size else math.nan,
            "clean_stop_max_s": float(clean_s.max()) if clean_s.size else math.nan,
            "patterns": sorted({s.detail for s in stops if s.outcome == "hung" and s.detail}),
            "failures": sorted({s.detail for s in stops if s.outcome == "failed"}),
            "wall_s": wall_s}


def lease_list(text: str) -> list:
    """--lease-s: comma-separated leases in seconds, or "profile" for the profile's own."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    for item in items:
        if item != "profile":
            try:
                seconds = float(item)
            except ValueError:
                seconds = math.nan
            if not 0 < seconds < math.inf:
                raise ConfigError("--lease-s", text, 'comma-separated seconds > 0 or "profile", e.g. profile,1')
    if not items:
        raise ConfigError("--lease-s", text, 'comma-separated seconds > 0 or "profile", e.g. profile,1')
    return items


def plot(out: Path, rows: list, stops: list, watchdog_s: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for row in rows:
        times = [s.stop_s for s in stops if s.arm == row["arm"] and s.outcome == "clean"]
        if times:
            ax[0].hist(times, bins=30, alpha=0.6, label=f"{row['arm']} ({len(times)} clean stops)")
    if watchdog_s > 0:
        ax[0].axvline(watchdog_s, color="r", ls="--", label=f"teardown watchdog {watchdog_s:g} s")
    ax[0].set_xlabel("SIGINT to exit (s)")
    ax[0].set_ylabel("stops")
    ax[0].legend(fontsize=8)
    x = np.arange(len(rows))
    rate = np.array([100 * r["hang_rate"] for r in rows])
    lo = np.array([100 * r["hang_rate_95"][0] for r in rows])
    hi = np.array([100 * r["hang_rate_95"][1] for r in rows])
    ax[1].bar(x, rate, yerr=[rate - lo, hi - rate], capsize=4)
    ax[1].set_xticks(x, [r["arm"] for r in rows])
    ax[1].set_ylabel("stops that hung in the teardown (%, 95% CI)")
    fig.tight_layout()
    fig.savefig(out / f"{BENCH}.png", dpi=100)
    plt.close(fig)


def run(args) -> int:
    require_range("--nodes", args.nodes, 2, MAX_NODES)
    require_range("--rounds", args.rounds, 1)
    require_range("--topics", args.topics, 1, 100)
    require_range("--rate-hz", args.rate_hz, 0.1, 1000)
    require_range("--run-s", args.run_s, 0, lo_open=True)
    require_range("--grace-s", args.grace_s, 1)
    leases = lease_list(args.lease_s)
    from .node_runtime import teardown_watchdog_s      # (imports rclpy: only the nodes need it, but one parser serves both)
    watchdog_s = 0.0 if args.gdb else teardown_watchdog_s()
    if args.gdb and shutil.which("gdb") is None:
        raise ConfigError("--gdb", True, "gdb on PATH (it attaches to a hung node for its native stacks)")
    source = selected_profile(os.environ)
    if source is None and any(lease != "profile" for lease in leases):
        raise ConfigError("--lease-s", args.lease_s, "a Fast DDS profile to set the lease in "
                          "(FASTRTPS_DEFAULT_PROFILES_FILE, as env.sh sets), or profile only")
    out = results_dir(BENCH, args.results)
    log_dir = out / "logs"
    shutil.rmtree(log_dir, ignore_errors=True)
    log_dir.mkdir(parents=True)
    from .ros_domain import claim_free_domain
    domain, domain_lock = claim_free_domain()
    base_env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "CBC_TEARDOWN_WATCHDOG_S": f"{watchdog_s:g}"}
    rows, stops = [], []
    try:
        for lease in leases:
            env, arm = dict(base_env), "profile" if lease == "profile" else f"lease {float(lease):g} s"
            if lease != "profile":
                profile = with_participant_lease(source, float(lease), out / f"fastdds_lease_{float(lease):g}s.xml")
                env.update({v: str(profile) for v in PROFILE_ENV_VARS})
            t0 = time.monotonic()
            arm_stops = []
            for r in range(args.rounds):
                arm_stops += run_round(arm, r, args, env, log_dir)
                bad = [s for s in arm_stops[-args.nodes:] if s.outcome != "clean"]
                print(f"[{arm}] round {r + 1}/{args.rounds}: "
                      + (", ".join(f"node {s.node} {s.outcome}" for s in bad) if bad else "all clean"), flush=True)
            rows.append(summarise(arm, lease, arm_stops, round(time.monotonic() - t0, 1)))
            stops += arm_stops
    finally:
        domain_lock.close()
    plot(out, rows, stops, watchdog_s)
    header = ["lease", "stops", "clean", "watchdog", "hung", "failed", "hang rate (95% CI)",
              "clean stop median / p95 / max (s)", "wall (s)"]
    table = [[r["arm"], r["stops"], r["clean"], r["watchdog"], r["hung"], r["failed"],
              f"{100 * r['hang_rate']:.2f}% [{100 * r['hang_rate_95'][0]:.2f}, {100 * r['hang_rate_95'][1]:.2f}]",
              f"{r['clean_stop_median_s']:.2f} / {r['clean_stop_p95_s']:.2f} / {r['clean_stop_max_s']:.2f}",
              r["wall_s"]] for r in rows]
    notes = [f"{args.nodes} busy_node processes per round ({args.topics} topics, {args.rate_hz:g} Hz each), "
             f"{args.rounds} rounds per lease, {args.run_s:g} s between the last start and the SIGINT, "
             f"teardown watchdog {watchdog_s:g} s ({'off: --gdb' if args.gdb else 'CBC_TEARDOWN_WATCHDOG_S or 4 s'}), "
             f"grace {args.grace_s:g} s. Logs of every stop that was not clean: logs/."]
    for r in rows:
        if r["patterns"] or r["failures"]:
            notes.append(f"{r['arm']}: deadlock patterns {r['patterns'] or '-'}; failures {r['failures'] or '-'}")
    write_results(BENCH, "cbc bench teardown", [("Stops of nodes stopped together, per participant lease", header, table)],
                  {"rows": rows, "stops": [asdict(s) for s in stops], "config": {k: v for k, v in vars(args).items()
                                                                                  if k != "func"}},
                  args.results, notes="\n\n".join(notes))
    failed = sum(r["failed"] for r in rows)
    return 1 if failed else 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench teardown", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--nodes", type=int, default=12, help=f"node processes per round (2-{MAX_NODES})")
    p.add_argument("--rounds", type=int, default=25, help="rounds per lease")
    p.add_argument("--topics", type=int, default=6, help="topics every node publishes and subscribes to")
    p.add_argument("--rate-hz", type=float, default=20.0, help="publications per topic and second")
    p.add_argument("--run-s", type=float, default=4.0, help="seconds from the last node spinning to the SIGINT")
    p.add_argument("--grace-s", type=float, default=10.0, help="seconds after the SIGINT before a node counts as hung")
    p.add_argument("--lease-s", default="profile,1", help='participant leases to compare (s; "profile" = its own)')
    p.add_argument("--gdb", action="store_true", help="teardown watchdog off; gdb's native stacks of a hung node")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
