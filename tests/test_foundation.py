"""Issue 2: the workspace, the environment and the first real-node exchange over DDS."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import INSTALL, REPO

PACKAGES = {
    "cbc_sim": ["sim_node", "recorder_node"],
}


def test_interfaces_import():
    from cbc_msgs.msg import DetectionArray, InteractionGraph, NeighborArray, SwarmState
    for message in (DetectionArray, InteractionGraph, NeighborArray, SwarmState):
        assert message.get_fields_and_field_types(), f"{message.__name__} has no fields"
    assert len(NeighborArray().neighbors) == 0


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_executables_installed_where_ros2_run_looks(package):
    for exe in PACKAGES[package]:
        path = INSTALL / package / "lib" / package / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"


def test_environment_selects_loopback_profile():
    profile = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "")
    assert Path(profile).is_file(), "env.sh must select the loopback Fast DDS profile"
    text = Path(profile).read_text()
    assert "<address>127.0.0.1</address>" in text and "<useBuiltinTransports>false" in text
    assert os.environ["ROS_DOMAIN_ID"].isdigit()


def test_two_nodes_exchange_cbc_message_and_exit_cleanly(ros_processes, tmp_path):
    bag = tmp_path / "gt_bag"
    t0 = time.monotonic()
    sim = ros_processes("cbc_sim", "sim_node", {"render": False, "scenario": "two_groups"})
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(bag), "topics": ["/swarm/ground_truth"]})
    rec.wait_for_output("first message on /swarm/ground_truth (cbc_msgs/msg/SwarmState)",
                        timeout_s=10.0 - (time.monotonic() - t0))
    assert sim.proc.poll() is None, sim.output()
    time.sleep(1.0)           # let it record a few messages before the interrupt
    for proc in (sim, rec):
        proc.interrupt()
    t_int = time.monotonic()
    for proc in (sim, rec):
        code = proc.wait(timeout=max(0.1, 5.0 - (time.monotonic() - t_int)))
        assert code == 0, f"{proc.cmd[0]} exited {code}:\n{proc.output()}"
        assert proc.children() == []
    assert time.monotonic() - t_int < 5.0
    from cbc_sim.bag import open_bag, read_messages
    reader = open_bag(bag)
    msgs = [m for _, _, m in read_messages(reader, ["/swarm/ground_truth"])]
    assert msgs and len(msgs[0].robots) == 5 and msgs[0].graph.num_agents == 5


def test_setup_refuses_wrong_python_before_changing_anything(tmp_path):
    py39 = subprocess.run(["bash", "-c", "command -v python3.9"], capture_output=True, text=True).stdout.strip()
    if py39:
        cmd = ["make", "-s", "setup", "PYTHON=python3.9"]
    else:
        cmd = ["make", "-s", "setup", "PYTHON=/nonexistent/python3.9"]
    before = sorted(p.name for p in REPO.iterdir())
    stamp = REPO / ".venv" / ".cbc_setup" / "requirements"
    mtime = stamp.stat().st_mtime if stamp.exists() else None
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert re.search(r"setup failed at step 1/5 \(python\)", proc.stderr), proc.stderr
    assert "3.11" in proc.stderr and "Nothing was changed" in proc.stderr
    assert sorted(p.name for p in REPO.iterdir()) == before
    assert (stamp.stat().st_mtime if stamp.exists() else None) == mtime


def test_setup_rerun_redoes_nothing_when_nothing_changed():
    proc = subprocess.run(["make", "-s", "setup"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "[setup 2/5] virtual environment .venv exists" in proc.stdout
    assert "[setup 3/5] Python packages up to date" in proc.stdout
    assert "[setup 4/5] ROS wheel CMake files already repaired" in proc.stdout
    assert "[setup 5/5] workspace cbc_ws up to date" in proc.stdout


def test_cbc_help_lists_subcommands():
    proc = subprocess.run(["cbc", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "sim" in proc.stdout and "bench" in proc.stdout
    proc = subprocess.run(["cbc", "nonsense"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown command" in proc.stderr


def test_cbc_finds_its_checkout_without_the_environment():
    """On a robot (`python3 tools/cbc launch --robot-id 1`, no env.sh, maybe a plain colcon build)
    cbc itself tells the launcher where config/, models/ and cbc_ws/install are."""
    env = {k: v for k, v in os.environ.items() if k != "CBC_ROOT"}
    code = ("import os, runpy; runpy.run_path('tools/cbc', run_name='cbc_as_module'); "
            "from cbc_policy import launcher; print(os.environ['CBC_ROOT']); print(launcher.REPO)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(REPO), str(REPO)]
    kept = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**env, "CBC_ROOT": "/elsewhere"},
                          capture_output=True, text=True, timeout=60)
    assert kept.stdout.split() == ["/elsewhere", "/elsewhere"], kept.stderr


def test_sources_pass_pyflakes():
    """No unused import or variable, no undefined name, no f-string without a field in the
    packages, tests and tools (`make lint` runs this test alone)."""
    paths = ["cbc_ws/src", "tests", "tools", "conftest.py"]
    proc = subprocess.run([sys.executable, "-m", "pyflakes", *paths], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, "pyflakes found:\n" + proc.stdout + proc.stderr


def test_ctrl_c_during_a_commands_imports_is_held_until_they_are_over(tmp_path):
    # An extension module interrupted in its initialisation may turn the KeyboardInterrupt into
    # an ImportError (numpy did, once); `cbc` holds Ctrl-C while it imports the command's module.
    (tmp_path / "interrupted_import.py").write_text(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(0.2)\n"
        "FINISHED = True\n"
        "def main(argv):\n"
        "    return 0\n")
    script = (
        # Python's own SIGINT handler, as an interactive start gets it: a test run started as a
        # background job (nohup make test &, some CI runners) passes SIGINT on ignored
        "import importlib.machinery, importlib.util, signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        f"loader = importlib.machinery.SourceFileLoader('cbc_tool', {str(REPO / 'tools' / 'cbc')!r})\n"
        "cbc = importlib.util.module_from_spec(importlib.util.spec_from_loader('cbc_tool', loader))\n"
        "loader.exec_module(cbc)\n"
        "try:\n"
        "    cbc.dispatch({'x': ('interrupted_import', '')}, ['x'], '', 'command')\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted after the import:', sys.modules['interrupted_import'].FINISHED)\n"
        "print('handler kept:', signal.getsignal(signal.SIGINT) is signal.default_int_handler)\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "interrupted after the import: True" in proc.stdout and "handler kept: True" in proc.stdout
