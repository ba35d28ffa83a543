"""Estimator settings from ROS 2 parameters files (cbc_estimation.replay); the replay of a bag
itself is in tests/test_estimator_node.py."""

from pathlib import Path

import pytest

from cbc_estimation.imm import DEFAULT_MODES
from cbc_estimation.estimator_parameters import estimator_settings
from cbc_estimation.replay import read_parameter_files
from cbc_sim.errors import CbcError

CONFIG = Path(__file__).resolve().parents[4] / "config" / "launch" / "estimator.yaml"


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_the_launch_configuration_gives_the_nodes_settings():
    settings = estimator_settings(read_parameter_files([CONFIG]), str(CONFIG))
    assert settings.params.sigma_mu2 == 2e-5 and settings.params.sigma_omega2 == 1e-4
    assert settings.params.sigma_p2 == 0.05 and settings.params.sigma_v2 == 0.1
    assert settings.imm is None
    assert settings.tracker_options == {"timeout_s": 1.0, "gate_probability": 0.9999, "merge_distance_m": 0.3,
                                        "capture_stamps": True}
    assert settings.ignored == []


def test_later_files_win_and_any_node_name_counts(tmp_path):
    fitted = write(tmp_path / "fitted.yaml", "/robot_1/estimator:\n  ros__parameters:\n    sigma_mu2: 3.0e-6\n"
                   "    bias_sigma_mu2: 1.0e-6\n    bias_time_s: 4.0\n    bias_consider: true\n"
                   "    motion_model: imm\n    imm_switch_rate_hz: 0.35\n    frame_id: robot_1/base_link\n"
                   "    colour: blue\n")
    settings = estimator_settings(read_parameter_files([CONFIG, fitted]))
    assert settings.params.sigma_mu2 == 3e-6 and settings.params.sigma_omega2 == 1e-4     # the rest from CONFIG
    assert settings.params.bias_consider and settings.params.has_bias
    assert settings.imm.switch_rate_hz == 0.35 and len(settings.imm.modes) == len(DEFAULT_MODES)
    assert settings.ignored == ["colour"]          # frame_id only shapes the output


@pytest.mark.parametrize("text,expected", [
    ("/**:\n  ros__parameters:\n    sigma_mu2: small\n", "sigma_mu2"),
    ("/**:\n  ros__parameters:\n    bias_consider: 1\n", "bias_consider"),
    ("/**:\n  ros__parameters:\n    motion_model: kalman\n", "plkf | imm"),
    ("/**:\n  ros__parameters:\n    imm_sigma_p2: [1.0e-6]\n    motion_model: imm\n", "imm_sigma_p2"),
    ("/**:\n  ros__parameters:\n    sigma_mu2: -1.0\n", "sigma_mu2"),
    ("/**:\n  sigma_mu2: 1.0e-6\n", "/**.ros__parameters"),
    ("[1, 2]\n", "expected a ROS 2 parameters file"),
    ("/**: {ros__parameters: [\n", "not valid YAML"),
])
def test_bad_parameters_files_are_refused_by_name(tmp_path, text, expected):
    path = write(tmp_path / "bad.yaml", text)
    with pytest.raises(CbcError) as err:
        estimator_settings(read_parameter_files([path]), str(path))
    assert expected in str(err.value) and str(path) in str(err.value)
    with pytest.raises(CbcError, match="cannot read"):
        read_parameter_files([tmp_path / "missing.yaml"])


def test_no_values_give_the_nodes_defaults_and_merge_follows_the_diameter():
    # estimator_node declares these very defaults (estimator_parameters.ESTIMATOR_PARAMETERS)
    settings = estimator_settings({})
    assert settings.min_hits == 3 and settings.motion_model == "plkf" and settings.imm is None
    assert settings.tracker_options["merge_distance_m"] == settings.params.diameter_m
    wider = estimator_settings({"diameter_m": 0.5})
    assert wider.tracker_options["merge_distance_m"] == 0.5
    assert estimator_settings({"diameter_m": 0.5, "merge_distance_m": 0.0}).tracker_options["merge_distance_m"] == 0


@pytest.mark.parametrize("values,expected", [
    ({"min_hits": 0}, "min_hits"),
    ({"min_hits": 2.5}, "a whole number"),
    ({"gate_probability": 1.5}, "[0.5, 0.99999]"),
    ({"merge_distance_m": "far"}, "merge_distance_m"),
    ({"capture_stamps": "yes"}, "capture_stamps"),
])
def test_values_outside_the_nodes_ranges_are_refused_by_name(values, expected):
    with pytest.raises(CbcError) as err:
        estimator_settings(values, "run.yaml")
    assert expected in str(err.value) and "run.yaml" in str(err.value)


def test_replay_scores_only_the_tracks_the_node_publishes():
    # One episode of the bench's synthetic detections: with min_hits 3 the first two
    # measurements of every track are not scored, as estimator_node does not publish them.
    from cbc_estimation.bench import SyntheticCamera, record_episode, run_filters
    from cbc_estimation.plkf import PLKFParams
    steps = record_episode(7, 4.0, SyntheticCamera(PLKFParams()), 3.0)
    every = run_filters(steps, PLKFParams(), 3.0, baselines=False)
    published = run_filters(steps, PLKFParams(), 3.0, baselines=False, min_hits=3)
    tracks = set(every["plkf_track"])
    assert tracks and set(published["plkf_track"]) <= tracks
    dropped = len(every["plkf_pos"]) - len(published["plkf_pos"])
    assert 0 < dropped <= 2 * len(tracks)   # fewer where a track's first measurements were out of range
