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
    assert bench.main(["--repeats", "2", "--detector", str(REPO / "models" / "detector_cpu.onnx"),
                       "--attention", str(REPO / "models" / "attention_cpu.onnx"), "--bag", str(bag),
                       "--graph", str(tmp_path / "graph"), "--results", str(tmp_path)]) == 0
    figures = json.loads((tmp_path / "bench_perception" / "bench_perception.json").read_text())["figures"]
    assert figures["matmul_ceiling_gflops"] > 1.0
    for key in ("cpu_stitch", "cpu_detect", "cpu_attention", "paper_stitch", "paper_detect", "paper_attention"):
        assert figures[key]["median_ms"] > 0
    sel = figures["selection"]["truth"]
    assert sel["tp"] + sel["fn"] > 0 and 0 <= sel["precision"] <= 1
