"""The committed default models (issue 8): each one's recorded command still makes a model of
the same shape and the same quality on tiny data, and the manifest matches the files."""

from __future__ import annotations

import json
import shutil

import pytest

from cbc_policy import default_models as dm
from cbc_sim.errors import InputError

MANIFEST = dm.load_manifest()


def test_manifest_records_command_seed_inputs_and_quality_for_every_model():
    assert {r.model for r in dm.RECIPES} == set(MANIFEST["models"])
    total_bytes = 0
    for name, entry in MANIFEST["models"].items():
        assert (dm.REPO / "models" / name).exists()
        assert entry["commands"] and all(c.startswith("cbc ") for c in entry["commands"])
        assert isinstance(entry["seed"], int) and entry["quality"]
        assert all(len(h) == 64 for h in entry["inputs"].values())
        total_bytes += entry["bytes"]
    assert total_bytes < 16e6          # "a few MB in all"


@pytest.mark.slow
@pytest.mark.parametrize("name", [r.model for r in dm.RECIPES])
def test_recorded_command_reproduces_the_model_on_tiny_data(name, tmp_path):
    r = dm.check_model(name, MANIFEST, tmp_path)
    assert r["same_shape"], f"{name}: the recipe now makes a model of another shape"
    assert abs(r["value"] - r["recorded"]) <= r["tolerance"], r


def test_a_changed_model_file_is_named(tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    name = "policy_cpu.npz"
    shutil.copy(dm.REPO / "models" / name, models / name)
    with open(models / name, "ab") as fh:
        fh.write(b"\0")
    monkeypatch.setattr(dm, "REPO", tmp_path)
    with pytest.raises(InputError, match=r"policy_cpu.npz, field 'sha256': expected [0-9a-f]{64}"):
        dm.check_model(name, MANIFEST, tmp_path)


def test_a_manifest_of_another_format_is_refused(tmp_path):
    bad = tmp_path / "MANIFEST.json"
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(InputError, match="field 'format': expected 'cbc-model-manifest'"):
        dm.load_manifest(bad)
    with pytest.raises(InputError, match="missing: the model manifest"):
        dm.load_manifest(tmp_path / "none.json")


def test_manifest_for_an_unknown_model_is_refused_before_anything_is_written(tmp_path):
    from cbc_sim.errors import ConfigError
    out = tmp_path / "MANIFEST.json"
    shutil.copy(dm.MANIFEST, out)
    before = out.read_text()
    with pytest.raises(ConfigError, match="models.*detector_cpu.onnx"):
        dm.write_manifest(out, only=["nope.onnx"])
    assert out.read_text() == before


def test_tiny_recipes_run_with_their_numerics_pinned_unless_the_environment_says_otherwise(tmp_path, monkeypatch):
    # oneDNN's AVX-512 kernels moved the tiny detector's mAP by 0.17 (dm.TINY_NUMERICS_ENV)
    import sys
    show = f"{sys.executable} -c \"import os; print('isa=' + os.environ.get('ONEDNN_MAX_CPU_ISA', 'unset'))\""
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    dm.run_commands([show], tmp_path, tmp_path / "pinned.log", dm.TINY_NUMERICS_ENV)
    assert "isa=AVX2" in (tmp_path / "pinned.log").read_text()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE")
    dm.run_commands([show], tmp_path, tmp_path / "own.log", dm.TINY_NUMERICS_ENV)
    assert "isa=AVX512_CORE" in (tmp_path / "own.log").read_text()
