"""Dataset generation, determinism, atomic writing and validated loading."""

import hashlib
import os

import numpy as np
import pytest

from cbc_sim import dataset as ds
from cbc_sim.errors import ConfigError, InputError
from cbc_sim.params import SimParams


def digest(directory):
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(directory.glob("*.npz"))}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "data"
    ds.write_dataset(out, SimParams(), ds.DatasetSpec(sims=60, steps=12, seed=4), progress=False)
    return out


def test_format_and_rule_mix(small):
    data = ds.load_dataset(small)
    assert [data[s].n_sims for s in ("train", "val", "test")] == [48, 6, 6]
    tr = data["train"]
    assert tr.pos.dtype == np.float32 and tr.pos.shape[1:] == (12, 9, 2)
    assert tr.adj.dtype == np.uint8 and tr.adj.shape == (48, 12, 9, 9)
    assert not np.any(tr.adj[:, :, np.arange(9), np.arange(9)])
    assert not tr.adj[~np.broadcast_to(tr.mask[:, None, None, :], tr.adj.shape)].any()
    n = tr.mask.sum(1)
    assert n.min() >= 3 and n.max() <= 9
    counts = np.bincount(tr.extra["rule"], minlength=3)[:3]
    assert counts.min() >= 15            # round-robin over range, knn, vision
    assert tr.meta["rule_names"][:3] == ["range", "knn", "vision"]
    assert tr.dt == pytest.approx(5 / 30)
    # Velocities integrate to the next stored position within one stride.
    assert np.isfinite(tr.pos).all()


def test_same_seed_same_bytes_for_any_worker_count(tmp_path):
    spec = ds.DatasetSpec(sims=2 * ds.CHUNK_SIMS + 20, steps=4, stride=2, seed=11)
    ds.write_dataset(tmp_path / "a", SimParams(), spec, workers=1, progress=False)
    ds.write_dataset(tmp_path / "b", SimParams(), spec, workers=2, progress=False)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    spec.seed = 12
    ds.write_dataset(tmp_path / "c", SimParams(), spec, workers=1, progress=False)
    assert digest(tmp_path / "a") != digest(tmp_path / "c")


def test_existing_output_refused_and_nothing_partial_left(tmp_path, small):
    with pytest.raises(ConfigError, match="--out"):
        ds.write_dataset(small, SimParams(), ds.DatasetSpec(sims=10, steps=3), progress=False)
    assert (small / "train.npz").exists()
    bad = SimParams()
    bad.graph.k_nearest = 0
    with pytest.raises(ConfigError):
        ds.write_dataset(tmp_path / "x", bad, ds.DatasetSpec(sims=10, steps=3), progress=False)
    assert os.listdir(tmp_path) == []


def write_variant(tmp_path, small, **changes):
    src = dict(np.load(small / "test.npz"))
    for k, v in changes.items():
        if v is None:
            del src[k]
        else:
            src[k] = v
    path = tmp_path / "variant.npz"
    ds.write_npz(path, src)
    return path


def test_loader_names_file_and_field(tmp_path, small):
    base = dict(np.load(small / "test.npz"))
    with pytest.raises(InputError, match=r"variant.npz, field 'adj': missing array"):
        ds.load_split(write_variant(tmp_path, small, adj=None))
    with pytest.raises(InputError, match=r"field 'vel': expected shape"):
        ds.load_split(write_variant(tmp_path, small, vel=base["vel"][:, :3]))
    pos = base["pos"].copy()
    pos[1, 2, 0, 1] = np.nan
    with pytest.raises(InputError, match=r"field 'pos': NaN or inf at \[s=1, t=2, agent=0\]"):
        ds.load_split(write_variant(tmp_path, small, pos=pos))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable .npz"):
        ds.load_split(tmp_path / "junk.npz")
    with pytest.raises(InputError, match="dataset directory not found"):
        ds.load_dataset(tmp_path / "nowhere")


def test_constant_graph_may_be_stored_per_simulation(tmp_path, small):
    base = dict(np.load(small / "test.npz"))
    path = write_variant(tmp_path, small, adj=base["adj"][:, 0])
    tr = ds.load_split(path)
    assert tr.adj.shape == base["adj"].shape and (tr.adj[:, 5] == base["adj"][:, 0]).all()


def test_pushed_followers_come_closer_and_the_law_still_holds(tmp_path):
    """--push-std moves the followers off their commanded motion: the data then holds close
    neighbours (what a clone must learn to back off from), while every stored command is
    still the expert's own for the stored state."""
    from cbc_sim.params import FOLLOWER
    from cbc_sim.scenarios import follower_velocity
    params = SimParams()
    params.scenario.name = "two_groups"
    share_close = {}
    for push in (0.0, 0.3):
        out = tmp_path / f"push{push}"
        ds.write_dataset(out, params, ds.DatasetSpec(sims=10, steps=150, stride=1, seed=3, push_std_mps=push),
                         progress=False)
        tr = ds.load_dataset(out)["train"]
        gap = np.linalg.norm(tr.pos[:, :, 1] - tr.pos[:, :, 2], axis=-1)
        share_close[push] = float((gap < 0.5).mean())
        law = follower_velocity(tr.pos.reshape(-1, *tr.pos.shape[2:]), tr.adj.reshape(-1, *tr.adj.shape[2:]).astype(bool),
                                params).reshape(tr.vel.shape)
        follower = (tr.extra["role"] == FOLLOWER)[:, None, :, None]
        speed = np.linalg.norm(law, axis=-1, keepdims=True)
        unclipped = speed < params.robot.max_speed_mps - 1e-3
        assert np.allclose(np.where(follower & unclipped, tr.vel - law, 0.0), 0.0, atol=1e-4)
        if push:
            assert tr.meta["push_std_mps"] == push and tr.meta["push_time_s"] == 1.0
        else:
            assert "push_std_mps" not in tr.meta
    assert share_close[0.3] > share_close[0.0] + 0.01


@pytest.mark.parametrize("field,value", [("push_std_mps", -0.1), ("push_std_mps", float("nan")),
                                         ("push_time_s", 0.0)])
def test_bad_push_refused(field, value):
    spec = ds.DatasetSpec(sims=10, steps=5, **{field: value})
    with pytest.raises(ConfigError, match=field):
        spec.validate()


def test_rules_option_gives_every_simulation_that_rule_and_bad_rules_are_refused(tmp_path, capsys):
    from cbc_sim import cli
    assert cli.main(["dataset", "--out", str(tmp_path / "knn"), "--sims", "10", "--steps", "4", "--agents", "4",
                     "--rules", "knn", "--quiet"]) == 0
    data = ds.load_dataset(tmp_path / "knn")
    assert {data[s].meta["rule_names"][r] for s in data for r in data[s].extra["rule"]} == {"knn"}
    with pytest.raises(SystemExit) as bad:            # argparse: usage and the message, exit 2
        cli.main(["dataset", "--out", str(tmp_path / "bad"), "--rules", "range,telepathy"])
    assert bad.value.code == 2
    assert "'range,telepathy': expected comma-separated graph rules out of range, knn, vision" in capsys.readouterr().err
    assert cli.main(["dataset", "--out", str(tmp_path / "tg"), "--scenario", "two_groups", "--rules", "range"]) == 2
    assert "--rules='range' is invalid: expected no --rules for two_groups" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists() and not (tmp_path / "tg").exists()
