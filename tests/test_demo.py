"""`cbc demo` itself (issue 8), on its tiny budget: every stage runs from an empty cache and
writes the report; a second run (--models-only) gets a new folder and retrains nothing.  The figures of a
tiny run mean nothing, so none is checked here beyond being present and finite."""

from __future__ import annotations

import json
import math
import subprocess

import pytest

from conftest import running_nodes

STAGES = ["1 record expert bag", "2 infer the graph (GVAE)", "3 attention labels",
          "4 train detector, attention, policy", "5 cloned swarm, full perception chain",
          "6 closed-loop evaluation of every selection", "7 report"]


def run_folders(results):
    return sorted(p for p in results.glob("demo_*") if p.name != "demo_cache")


def demo(results, timeout_s, *options):
    return subprocess.run(["cbc", "demo", "--budget", "tiny", "--results", str(results), *options],
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.slow
def test_the_demo_runs_every_stage_and_a_second_run_reuses_its_models(tmp_path):
    first = demo(tmp_path, 900)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    runs = run_folders(tmp_path)
    assert len(runs) == 1
    report = json.loads((runs[0] / "report.json").read_text())
    assert [s[0] for s in report["stages"]] == STAGES[:-1]      # the report is written by the last one
    assert all(f"[demo] {name}:" in first.stdout for name in STAGES)
    assert math.isfinite(report["closed_loop"]["amd_m"]) and report["graph"]
    assert {"gvae", "knn", "range", "truth", "vision"} <= set(report["policies"])
    md = (runs[0] / "report.md").read_text()
    assert "slowest stage:" in md and "## Commands" in md and "cbc launch --robots 5" in md
    html = (runs[0] / "report.html").read_text()
    assert "<h1>CBC demo report</h1>" in html and "<table" in html and "closed_loop_distance.png" in html
    assert (runs[0] / "bags" / "closed_loop").is_dir() and (runs[0] / "bags" / "expert").is_dir()
    assert not running_nodes(), "nodes left running after the demo"

    # the second run stops after the models (--models-only): stages 5 and 6 ran above, and
    # what a second run must show is that it finds every model in the cache
    second = demo(tmp_path, 600, "--models-only")
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    runs = run_folders(tmp_path)
    assert len(runs) == 2, "the second run must get a folder of its own"
    report = json.loads((runs[1] / "report.json").read_text())
    assert [s[0] for s in report["stages"]] == STAGES[:4]
    assert report["closed_loop"] is None and report["policies"] is None
    assert f"[demo] {STAGES[4]}" not in second.stdout and f"[demo] {STAGES[-1]}:" in second.stdout
    commands = (runs[1] / "report.md").read_text()
    assert "cbc launch" not in commands and "cbc bench policy" not in commands
    for made in ("cbc gvae train", "cbc detector train", "cbc attention train", "cbc policy train"):
        line = next(c for c in commands.splitlines() if made in c)
        assert line.endswith("# cached"), f"retrained on an unchanged input: {line}"
