"""`cbc bench teardown` (cbc_sim.teardown_bench): busy nodes started and stopped together
through the nodes' own stop path, every stop sorted; and the participant lease it varies
really reaches Fast DDS."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from cbc_sim.teardown_bench import classify, deadlock_pattern, wilson_interval

# A busy_node is killed (no goodbye to the others) and a second process measures how long its
# publisher stays known: the lease, as Fast DDS has it.
LEASE_PROBE = """
import os, signal, subprocess, sys, time
import rclpy
busy = subprocess.Popen([sys.executable, "-c", "import sys; from cbc_sim.node_start import node_main; "
                         "sys.exit(node_main('cbc_sim.busy_node')())"], stdout=subprocess.PIPE, text=True)
assert busy.stdout.readline().strip() == "busy_node: spinning"
rclpy.init()
probe = rclpy.create_node("lease_probe")
deadline = time.monotonic() + 30
while probe.count_publishers("/bench_teardown_0") == 0 and time.monotonic() < deadline:
    rclpy.spin_once(probe, timeout_sec=0.1)
assert probe.count_publishers("/bench_teardown_0") == 1
busy.send_signal(signal.SIGKILL)
busy.wait()
t0 = time.monotonic()
while probe.count_publishers("/bench_teardown_0") and time.monotonic() - t0 < 30:
    rclpy.spin_once(probe, timeout_sec=0.05)
print(f"gone after {time.monotonic() - t0:.2f} s")
"""


def test_the_benchs_participant_lease_reaches_fast_dds(tmp_path):
    from cbc_sim.dds_profile import PROFILE_ENV_VARS, with_participant_lease
    profile = with_participant_lease(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"], 1.0, tmp_path / "lease.xml")
    env = {**os.environ, **{v: str(profile) for v in PROFILE_ENV_VARS}}
    proc = subprocess.run([sys.executable, "-c", LEASE_PROBE], capture_output=True, text=True, timeout=90, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    gone_s = float(proc.stdout.split("gone after ")[1].split()[0])
    # Fast DDS's default lease is 20 s (19.97 s measured with the loopback profile as it is)
    assert gone_s < 5.0, proc.stdout


def test_nodes_stopped_together_stop_clean_or_by_their_watchdog_and_the_results_are_written(tmp_path):
    proc = subprocess.run(["cbc", "bench", "teardown", "--nodes", "6", "--rounds", "2", "--run-s", "1",
                           "--lease-s", "profile,1", "--results", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    out = tmp_path / "bench_teardown"
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads((out / "bench_teardown.json").read_text())["figures"]
    assert [r["arm"] for r in figures["rows"]] == ["profile", "lease 1 s"]
    assert sorted({s["arm"] for s in figures["stops"]}) == ["lease 1 s", "profile"]      # each row's stops
    for row in figures["rows"]:
        assert row["stops"] == 12 and row["failed"] == 0, row
        # Fast DDS's teardown deadlock may strike a stop (about 1 in 200 here): the watchdog ends
        # it, so none may hang past the grace
        assert row["clean"] + row["watchdog"] == 12 and row["hung"] == 0, row
        assert 0 < row["clean_stop_median_s"] < 10, row
    kept = sorted(p.name for p in (out / "logs").iterdir())
    assert kept == sorted(s["log"] for s in figures["stops"] if s["outcome"] != "clean")
    assert (out / "bench_teardown.png").stat().st_size > 0
    assert "| lease 1 s | 12 |" in (out / "bench_teardown.md").read_text()


@pytest.mark.parametrize("args, named", [(["--lease-s", "0"], "--lease-s"), (["--lease-s", "soon"], "--lease-s"),
                                         (["--nodes", "1"], "--nodes"), (["--run-s", "0"], "--run-s")])
def test_a_bad_option_is_named_before_any_node_starts(tmp_path, args, named):
    proc = subprocess.run(["cbc", "bench", "teardown", *args, "--results", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and named in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "bench_teardown").exists()


def test_each_stop_is_sorted_by_its_exit_and_a_deadlock_by_its_stacks():
    assert classify(0, "") == "clean"
    assert classify(1, "Timeout (0:00:04)!\nThread 0x...") == "watchdog"
    assert classify(1, "Traceback ...\nRuntimeError: x") == "failed"
    assert classify(-9, "") == "failed"
    assert classify(None, "") == "hung"
    issue_6502 = ("Thread 9 (dds.udp.65168):\n#6 ResourceEvent::unregister_timer\n#11 PDP::removeWriterProxyData\n"
                  "\nThread 8 (dds.ev.0):\n#4 PDP::check_remote_participant_liveliness\n"
                  "\nThread 1 (python):\n#1 ResourceEvent::unregister_timer\n#4 DataReaderImpl::stop")
    assert deadlock_pattern(issue_6502) == "#6502"
    set_listener = ("Thread 1 (python):\n#0 std::chrono::_V2::steady_clock::now()\n"
                    "#1 eprosima::fastdds::dds::DomainParticipant::set_listener(\n"
                    "#3 rmw_fastrtps_shared_cpp::destroy_participant(\n")
    assert deadlock_pattern(set_listener) == "set_listener"
    assert deadlock_pattern(issue_6502.replace("check_remote_participant_liveliness", "event_loop")) == "unknown"


def test_the_hang_rate_interval_holds_zero_and_all():
    lo, hi = wilson_interval(0, 300)
    assert lo == pytest.approx(0.0) and 0.005 < hi < 0.02
    lo, hi = wilson_interval(300, 300)
    assert hi == pytest.approx(1.0) and lo > 0.98
    lo, hi = wilson_interval(3, 300)
    assert lo < 0.01 < hi
