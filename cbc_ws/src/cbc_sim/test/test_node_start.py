"""cbc_sim.node_start: a SIGINT that lands while a node module imports waits for the imports
to finish, then stops the process with exit code 0 before the node's main runs.

Each case runs in its own interpreter (the hold changes the process's signal mask) with a
node module that sends itself SIGINT half-way through its import, the moment a C extension's
initialisation would be interrupted on a robot."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cbc_sim.node_start import default_sigint

NODE_MODULE = textwrap.dedent("""
    import os, signal
    from pathlib import Path

    if os.environ.get("SEND_SIGINT") == "1":
        os.kill(os.getpid(), signal.SIGINT)
    if os.environ.get("SEND_SIGUSR1") == "1":
        os.kill(os.getpid(), signal.SIGUSR1)
    total = sum(range(100_000))  # plenty of bytecodes at which Python would raise KeyboardInterrupt
    Path("imported").write_text(str(total))


    def main():
        Path("main_ran").write_text("yes")
        return 7
""")


def run_entry(tmp_path: Path, *, send_sigint: bool, held: bool,
              send_sigusr1: bool = False) -> subprocess.CompletedProcess:
    (tmp_path / "fake_node.py").write_text(NODE_MODULE)
    if held:
        program = "import sys; from cbc_sim.node_start import node_main; sys.exit(node_main('fake_node')())"
    else:
        program = "import sys, fake_node; sys.exit(fake_node.main())"
    env = {"PYTHONPATH": f"{tmp_path}:{':'.join(sys.path)}", "SEND_SIGINT": "1" if send_sigint else "0",
           "SEND_SIGUSR1": "1" if send_sigusr1 else "0"}
    # SIGINT at its default in the child, so that Python installs its handler: a test run started as
    # a background job of a non-interactive shell (`nohup make test &`) has it ignored, and the
    # child would inherit that (seen 2026-12-21: the fake node's SIGINT dropped, its main ran)
    return subprocess.run([sys.executable, "-c", program], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=60, preexec_fn=default_sigint)


def test_a_sigint_during_the_import_lets_the_import_finish_and_exits_0(tmp_path):
    result = run_entry(tmp_path, send_sigint=True, held=True)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "imported").exists(), "the import was cut short"
    assert not (tmp_path / "main_ran").exists(), "the node started although it was told to stop"
    assert "Traceback" not in result.stderr, result.stderr


def test_without_the_hold_the_same_sigint_cuts_the_import_short(tmp_path):
    # What the hold prevents (inside a C extension this becomes "ImportError: initialization failed").
    result = run_entry(tmp_path, send_sigint=True, held=False)
    assert result.returncode != 0 and "KeyboardInterrupt" in result.stderr, result.stderr
    assert not (tmp_path / "imported").exists()


def test_with_no_signal_main_runs_and_its_exit_code_is_the_process_s(tmp_path):
    result = run_entry(tmp_path, send_sigint=False, held=True)
    assert result.returncode == 7, result.stderr
    assert (tmp_path / "main_ran").read_text() == "yes"


def test_sigusr1_during_the_import_dumps_the_stacks_and_the_node_starts(tmp_path):
    result = run_entry(tmp_path, send_sigint=False, held=True, send_sigusr1=True)
    assert result.returncode == 7, result.stderr            # not killed by SIGUSR1's default action
    assert "fake_node.py" in result.stderr and "import_module" in result.stderr, result.stderr
    assert (tmp_path / "main_ran").exists()


@pytest.mark.parametrize("package", ["cbc_sim", "cbc_perception", "cbc_estimation", "cbc_policy"])
def test_every_console_script_goes_through_node_main(package):
    # setup.py's entry points name console_scripts.<exe>; each must be a node_main wrapper
    # whose module has a main, so that `ros2 run <pkg> <exe>` gets the hold.
    import importlib
    scripts = importlib.import_module(f"{package}.console_scripts")
    setup_py = Path(__file__).resolve().parents[2] / package / "setup.py"
    named = [line.split("=")[0].strip().strip('"') for line in setup_py.read_text().splitlines()
             if f"{package}.console_scripts:" in line]
    assert named, f"{setup_py}: no console script goes through {package}.console_scripts"
    for exe in named:
        entry = getattr(scripts, exe)
        assert entry.__name__ == f"main_of_{exe}", f"{package}.console_scripts.{exe} is not a node_main wrapper"
