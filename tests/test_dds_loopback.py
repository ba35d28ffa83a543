"""DDS traffic of the project's nodes never leaves the machine (issue 2: loopback-only profile).

Two real nodes run under strace; every IPv4 destination of every datagram they send
(sendto/sendmsg/connect) must be a loopback address.
"""

from __future__ import annotations

import re
import shutil
import subprocess

from conftest import executable

ADDR = re.compile(r'(sendto|sendmsg|connect)\(.*?sin_addr=inet_addr\("([0-9.]+)"\)')


def test_all_datagrams_go_to_loopback(tmp_path):
    strace = shutil.which("strace")
    assert strace, "strace is needed for this test (Debian package strace)"
    trace = tmp_path / "trace.txt"
    cmd = [strace, "-f", "-qq", "-e", "trace=sendto,sendmsg,connect", "-o", str(trace), "bash", "-c",
           f"{executable('cbc_sim', 'sim_node')} --ros-args -p render:=false -p duration_s:=4.0 & "
           f"{executable('cbc_sim', 'recorder_node')} --ros-args -p out:={tmp_path / 'bag'} "
           f"-p \"topics:=['/swarm/ground_truth']\" & "
           "sleep 7; kill -INT %2; wait"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = trace.read_text()
    addrs = [m.group(2) for m in ADDR.finditer(text)]
    assert len(addrs) > 20, "expected DDS traffic between the two nodes"
    outside = sorted({a for a in addrs if not a.startswith("127.")})
    assert not outside, f"DDS datagrams to non-loopback addresses: {outside}"
