"""cbc launch refuses bad input before anything starts, naming the option and the fix."""

from __future__ import annotations

import re
import subprocess
import warnings
from pathlib import Path

import pytest

from conftest import REPO, guarded_processes, robot_site_env, running_nodes


def launch(tmp_path, *extra):
    cmd = ["cbc", "launch", "--run-dir", str(tmp_path / "runs"), "--duration", "1", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("extra, expected", [
    (["--scenario", "maze"], "--scenario='maze' is invalid: expected two_groups or flocking"),
    (["--profile", "huge"], "--profile='huge' is invalid: expected cpu or paper"),
    (["--mode", "dance"], "--mode='dance' is invalid: expected expert or cloned"),
    (["--selection", "psychic"], "--selection='psychic' is invalid: expected gvae | range | knn | vision | truth"),
    (["--robots", "7"], "--robots=7 is invalid: expected 3-5 for two_groups"),
    (["--scenario", "flocking", "--robots", "1"], "--robots=1 is invalid: expected 2-64 for flocking"),
    (["--scenario", "flocking", "--rules", "range,telepathy"], "expected comma-separated graph rules out of range, "
     "knn, vision"),
    (["--scenario", "flocking", "--area", "0"], "--area=0.0 is invalid: expected a side > 0 m"),
    (["--rules", "range"], "--rules=('range',) is invalid: expected flocking (two_groups has its own graph"),
    (["--area", "2"], "--area=2.0 is invalid: expected flocking (two_groups has its own graph"),
    (["--detector", "/nonexistent/detector.onnx"], "make it with: cbc detector train"),
    (["--profile", "paper"], "models/detector_paper.onnx (make it with: cbc detector train"),
    (["--params", "brain=x.yaml"], "--params='brain=x.yaml' is invalid: expected NODE=FILE with NODE one of sim, "),
    (["--params", "estimator=/nonexistent/fitted.yaml"], "/nonexistent/fitted.yaml: cannot read parameters file"),
])
def test_bad_input_is_refused_before_anything_starts(tmp_path, extra, expected):
    proc = launch(tmp_path, *extra)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert expected in proc.stderr, proc.stderr
    assert not list((tmp_path / "runs").glob("launch_*")), "a run folder was made for a refused launch"


def test_a_model_made_for_another_profile_is_refused(tmp_path):
    # the cpu detector given to a paper-profile launch
    proc = launch(tmp_path, "--profile", "paper", "--detector", str(REPO / "models" / "detector_cpu.onnx"),
                  "--attention", str(REPO / "models" / "attention_cpu.onnx"))
    assert proc.returncode == 2
    assert "a detector made for the 'paper' profile (this one is for 'cpu')" in proc.stderr
    assert "cbc detector train --profile paper" in proc.stderr


FITTED_ESTIMATOR_PARAMS = "/**:\n  ros__parameters:\n    sigma_mu2: 3.3e-06\n    sigma_omega2: 4.4e-05\n"


def run_robot_mode(tmp_path, *extra, env: dict | None = None) -> tuple[str, Path]:
    """`cbc launch --robot-id 1` with a fitted noise model on top of the estimator's configuration
    (cbc plkf fit-noise writes such files), stopped by SIGINT after 8 s: (its output, run folder)."""
    import signal
    import time
    fitted = tmp_path / "fitted.yaml"
    fitted.write_text(FITTED_ESTIMATOR_PARAMS)
    proc = subprocess.Popen(["cbc", "launch", "--robot-id", "1", "--run-dir", str(tmp_path / "runs"),
                             "--params", f"estimator={fitted}", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    time.sleep(8.0)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=20)       # a launcher that hangs on stopping fails here
    assert proc.returncode == 0, out
    return out, next((tmp_path / "runs").glob("launch_*"))


def assert_stopped_on_sigint(out: str, processes: int) -> None:
    """Every process stopped on the launcher's SIGINT within its 5 s grace; none waited for its SIGKILL.
    (No wall-clock bound: the launcher's own exit after its nodes' took the whole stop to 5.10 s
    once on a loaded machine, with every node stopped on SIGINT.)"""
    if "killed:" in out:
        # One exception, rare and not understood (README, "Running the swarm"): a node that took
        # its clean way out and hangs inside rclpy's own destroy_node (CI once, 1 in 100 local
        # launches, 40 of them under load).  Tolerated only with that stack, and reported; any other kill fails.
        stacks = out.split("(its stacks at the SIGUSR1):")[1:]
        assert stacks and all("rclpy/node.py" in st and "in destroy_node" in st and "in run_nodes" in st
                              for st in stacks), out
        warnings.warn(f"a node hung in rclpy's destroy_node and was killed:\n{out}")
    else:
        assert f"{processes} of {processes} processes stopped on SIGINT within" in out, out
    left = running_nodes()
    assert left == [], f"orphan processes: {left}"


def test_robot_mode_starts_one_robots_five_nodes_and_stops_cleanly(tmp_path):
    out, run = run_robot_mode(tmp_path)
    assert_stopped_on_sigint(out, 5)
    logs = sorted(p.name for p in run.glob("logs/*.log"))
    assert logs == [f"robot_1_{n}.log" for n in ("attention", "controller", "detector", "estimator", "stitcher")]
    estimator_log = (run / "logs" / "robot_1_estimator.log").read_text()
    assert "sigma_mu2 3.3e-06," in estimator_log and "sigma_omega2 4.4e-05 rad^2" in estimator_log
    assert not any(p.name == "sim.log" for p in (tmp_path / "runs").rglob("*.log"))


def test_single_process_robot_mode_runs_the_five_nodes_in_one_process_each_with_its_parameters(tmp_path):
    # as on a robot with ROS from apt and rosdep: the development set cannot be imported in the
    # robot's process (tests/robot_site), so its nodes and models load without it
    imports_log = tmp_path / "robot_imports.log"
    out, run = run_robot_mode(tmp_path, "--single-process", env=robot_site_env(imports_log))
    assert_stopped_on_sigint(out, 1)
    assert list(guarded_processes(imports_log).values()) == ["robot_stack"]
    assert sorted(p.name for p in run.glob("logs/*.log")) == ["robot_1.log"]
    log = (run / "logs" / "robot_1.log").read_text()
    for node in ("stitcher", "detector", "attention", "estimator", "controller"):
        assert f"[robot_1.{node}]:" in log, f"{node} did not start:\n{log}"
    # the detector and the attention node both call their file `model`: each its own section
    assert re.search(r"\[robot_1\.detector\]: model \S*detector_cpu\.onnx", log), log
    assert re.search(r"\[robot_1\.attention\]: model \S*attention_cpu\.onnx", log), log
    assert "sigma_mu2 3.3e-06," in log and "sigma_omega2 4.4e-05 rad^2" in log
    assert "[robot_1.stitcher]: 4 cameras (camera_0/image_raw," in log


def test_a_second_simulation_on_the_same_ros_domain_is_refused(tmp_path, ros_processes):
    # Two simulations on one domain would mix their /clock, ground truth and robot topics.
    sim = ros_processes("cbc_sim", "sim_node", {"scenario": "two_groups", "render": False, "duration_s": 60.0})
    sim.wait_for_output("robots, mode", timeout_s=30)
    proc = launch(tmp_path, "--mode", "expert")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "ROS_DOMAIN_ID" in proc.stderr and "export ROS_DOMAIN_ID=N with another N" in proc.stderr, proc.stderr
    assert not list((tmp_path / "runs").glob("launch_*")), "a run folder was made for a refused launch"


def test_a_simulation_stopped_before_its_duration_exits_130(tmp_path):
    import signal
    import time
    proc = subprocess.Popen(["cbc", "launch", "--mode", "expert", "--robots", "3", "--duration", "120",
                             "--run-dir", str(tmp_path / "runs")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    time.sleep(5.0)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    # Not 0: a caller (the next episode of an evaluation) must not take it for a finished run.
    assert proc.returncode == 130, out
    assert "before the simulation reached its duration" in out
    assert running_nodes() == [], "orphan processes"


def test_a_process_that_ignores_sigint_is_named_and_killed(tmp_path, capsys):
    import sys
    import time
    from cbc_policy.launcher import LaunchPlan, Launcher, Proc
    # like a CBC node, it writes its stacks on SIGUSR1 (cbc_sim.node_start)
    ignores = Proc("stubborn", [sys.executable, "-c", "import faulthandler, signal, time; "
                                "faulthandler.register(signal.SIGUSR1, all_threads=True); signal.signal(signal.SIGINT, "
                                "signal.SIG_IGN); print('re' + 'ady', flush=True); time.sleep(60)"], tmp_path / "stubborn.log")
    stops = Proc("polite", [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGINT, "
                             "signal.default_int_handler); print('re' + 'ady', flush=True); time.sleep(60)"],
                 tmp_path / "polite.log")
    # stops, but with exit code 1, as a node whose teardown watchdog fired (node_runtime.teardown)
    fails = Proc("watchdogged", [sys.executable, "-c", "import signal, sys, time; signal.signal(signal.SIGINT, "
                                 "lambda *a: sys.exit(1)); print('re' + 'ady', flush=True); time.sleep(60)"],
                 tmp_path / "watchdogged.log")
    # each sets its SIGINT handling itself: a test run as a background job inherits SIGINT ignored
    launcher = Launcher(LaunchPlan(procs=[ignores, stops, fails], run_dir=tmp_path), max_restarts=0)
    for p in launcher.lp.procs:
        p.start({})
    deadline = time.monotonic() + 20
    # (the log's first line is the command itself, which spells the word apart)
    while not all("\nready" in p.tail() for p in launcher.lp.procs):
        assert time.monotonic() < deadline, [p.tail() for p in launcher.lp.procs]
        time.sleep(0.05)
    launcher.shutdown(grace_s=1.0)
    out = capsys.readouterr().out
    assert "2 of 3 processes stopped on SIGINT" in out
    # a stop with an exit code of its own is named; one by the signal (polite: -SIGINT) is not
    assert f"stopped with a non-zero exit code: watchdogged (1; its log: {tmp_path / 'watchdogged.log'})\n" in out
    assert f"killed: stubborn (their logs: {tmp_path / 'stubborn.log'})" in out
    # where it hung reaches the launcher's own output, not only a log that may be gone
    stacks = out.split(f"last lines of {tmp_path / 'stubborn.log'} (its stacks at the SIGUSR1):", 1)[1]
    assert "most recent call first" in stacks and 'File "<string>", line 1 in <module>' in stacks, out
    assert all(p.popen.returncode is not None for p in (ignores, stops, fails))


def test_a_crashing_node_is_restarted_up_to_the_limit_then_the_launch_stops(tmp_path, capsys):
    import sys
    from cbc_policy.launcher import LaunchPlan, Launcher, Proc
    starts = tmp_path / "starts"
    crashy = Proc("crashy", [sys.executable, "-c", f"open({str(starts)!r}, 'a').write('x'); raise SystemExit(3)"],
                  tmp_path / "crashy.log")
    sim = Proc("sim", [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGINT, "
                       "signal.default_int_handler); time.sleep(60)"], tmp_path / "sim.log")
    assert Launcher(LaunchPlan(procs=[crashy, sim], run_dir=tmp_path), max_restarts=2).run() == 1
    out = capsys.readouterr().out
    assert starts.read_text() == "xxx"                   # the first start and two restarts
    assert "process crashy exited with 3" in out and "restarting crashy (2/2)" in out
    assert "crashy crashed 3 times (limit 2 restarts); stopping" in out
    assert sim.popen.returncode is not None              # the rest of the launch stopped with it


def test_with_cbc_launch_gdb_a_stuck_process_gets_its_native_stacks_dumped(tmp_path, capsys, monkeypatch):
    """CBC_LAUNCH_GDB=1: before the SIGKILL, gdb writes every thread's native stack into the
    stuck process's log and its main thread's into the launcher's output (launcher.native_stacks)."""
    import shutil
    import sys
    import time
    from cbc_policy.launcher import LaunchPlan, Launcher, Proc, native_stacks
    monkeypatch.setenv("PATH", str(tmp_path))                      # no gdb there
    assert native_stacks(1, tmp_path / "none.log") == "(no gdb on PATH)"
    monkeypatch.undo()
    if shutil.which("gdb") is None:
        pytest.skip("gdb is not installed on this machine")
    probe = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        attach = subprocess.run(["gdb", "-p", str(probe.pid), "-batch", "-ex", "info threads"], capture_output=True,
                                text=True, timeout=60)
    finally:
        probe.kill()
    if "ptrace" in attach.stderr.lower() and "Thread" not in attach.stdout:
        pytest.skip(f"gdb may not attach here (ptrace): {attach.stderr.strip()[:200]}")
    monkeypatch.setenv("CBC_LAUNCH_GDB", "1")
    stuck = Proc("stuck", [sys.executable, "-c", "import faulthandler, signal, time; faulthandler.register("
                           "signal.SIGUSR1); signal.signal(signal.SIGINT, signal.SIG_IGN); print('re' + 'ady', "
                           "flush=True); time.sleep(120)"], tmp_path / "stuck.log")
    launcher = Launcher(LaunchPlan(procs=[stuck], run_dir=tmp_path), max_restarts=0)
    stuck.start({})
    deadline = time.monotonic() + 20
    while "\nready" not in stuck.tail():
        assert time.monotonic() < deadline, stuck.tail()
        time.sleep(0.05)
    launcher.shutdown(grace_s=0.5)
    out = capsys.readouterr().out
    shown = out.split(f"native stacks of stuck (gdb, into {tmp_path / 'stuck.log'}):", 1)[1]
    assert shown.lstrip().startswith("Thread 1 ") and "#0 " in shown, out
    assert "===== native stacks (gdb -p" in (tmp_path / "stuck.log").read_text()
    assert stuck.popen.returncode is not None


def test_ctrl_c_while_the_launcher_still_imports_exits_130_without_a_traceback(tmp_path):
    import signal
    import time

    from cbc_sim.node_start import default_sigint
    # SIGINT at its default, so that Python installs its handler (a background job inherits it ignored)
    proc = subprocess.Popen(["cbc", "launch", "--mode", "expert", "--robots", "3", "--duration", "120",
                             "--run-dir", str(tmp_path / "runs")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, preexec_fn=default_sigint)
    # numpy's core library mapped: the launcher's imports have begun (Python's own start-up is
    # over) and go on for about 0.1 s more, before the launcher sets its own SIGINT handling
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and "_multiarray_umath" not in open(f"/proc/{proc.pid}/maps").read():
        time.sleep(0.001)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130, out
    assert "Traceback" not in out, out
    assert running_nodes() == [], "orphan processes"


def test_the_simulator_alone_gets_a_shared_memory_segment_that_holds_its_frames(tmp_path):
    # Its camera frames of a step leave at once; Fast DDS's 512 KiB segment lost the oldest of
    # them (tests/test_dds_shared_memory.py). The robots' nodes keep the project's profile.
    import os
    import xml.etree.ElementTree as ET
    from cbc_policy.launcher import build_parser, plan
    from cbc_sim.camera import load_rig
    from cbc_sim.dds_profile import PROFILE_ENV_VARS, step_frames_bytes
    lp = plan(build_parser().parse_args(["--scenario", "flocking", "--robots", "9", "--mode", "cloned",
                                         "--run-dir", str(tmp_path / "runs")]))
    sim = next(p for p in lp.procs if p.name == "sim")
    profile = lp.run_dir / "fastdds_sim.xml"
    assert sim.env == {v: str(profile) for v in PROFILE_ENV_VARS}
    assert [p.name for p in lp.procs if p.env] == ["sim"]
    ns = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"
    root = ET.parse(profile).getroot()
    shm = [d for d in root.iter(f"{ns}transport_descriptor") if d.findtext(f"{ns}type") == "SHM"]
    assert len(shm) == 1 and int(shm[0].findtext(f"{ns}segment_size")) >= 2 * step_frames_bytes(load_rig(), 9)
    # the rest of the profile is the one the environment selected: loopback only
    source = ET.parse(os.environ["FASTDDS_DEFAULT_PROFILES_FILE"]).getroot()
    assert [a.text for a in root.iter(f"{ns}address")] == [a.text for a in source.iter(f"{ns}address")] == \
        ["127.0.0.1", "127.0.0.1"]
    # no frames, no segment of its own
    lp = plan(build_parser().parse_args(["--mode", "expert", "--run-dir", str(tmp_path / "runs")]))
    assert all(p.env == {} for p in lp.procs)
