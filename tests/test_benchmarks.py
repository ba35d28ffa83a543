"""Benchmarks run end to end on small inputs and write their tables (the figures themselves are
reported by `cbc bench ...`, not asserted here)."""

from __future__ import annotations

from conftest import REPO


def test_bench_writes_latency_and_selection_tables(tmp_path):
    import json

    from cbc_perception import bench
    from cbc_policy.graph_inference import infer_bag
    bag = REPO / "bags" / "sample_two_groups"
    infer_bag(REPO / "models" / "gvae_cpu.pt", bag, tmp_path / "graph")
    assert bench.main(["--repeats", "2", "--sync-runs", "1", "--selection", "cpu", str(REPO / "models" / "detector_cpu.onnx"),
                       str(REPO / "models" / "attention_cpu.onnx"), str(bag), str(tmp_path / "graph"),
                       "--results", str(tmp_path)]) == 0
    report = tmp_path / "bench_perception"
    figures = json.loads((report / "bench_perception.json").read_text())["figures"]
    assert figures["matmul_ceiling_gflops"] > 1.0
    for key in ("cpu_stitch", "cpu_detect", "cpu_attention", "paper_stitch", "paper_detect", "paper_attention"):
        assert figures[key]["median_ms"] > 0
    assert set(figures["frame_sync"]) >= {"ideal | FrameSync", "ideal | equal stamps, else wait_s (until 2026-12-21)"}
    sel = figures["selection"]["cpu"]["truth"]
    assert sel["tp"] + sel["fn"] > 0 and 0 <= sel["precision"] <= 1
    # The committed models' budget comes from models/MANIFEST.json.
    assert "cbc detector train" in (report / "bench_perception.md").read_text()


def test_bench_perception_refuses_a_bad_selection_set(tmp_path, capsys):
    from cbc_perception import bench
    models = REPO / "models"
    good = [str(models / "detector_cpu.onnx"), str(models / "attention_cpu.onnx"), str(REPO / "bags" / "sample_two_groups")]
    assert bench.main(["--selection", "jetson", *good, good[2], "--results", str(tmp_path)]) == 2
    assert "--selection PROFILE='jetson'" in capsys.readouterr().err
    assert bench.main(["--selection", "cpu", *good, str(tmp_path / "no_graph"), "--results", str(tmp_path)]) == 2
    assert "--selection cpu GRAPH" in capsys.readouterr().err
    assert not (tmp_path / "bench_perception").exists()      # refused before any work
