"""Estimator settings from ROS 2 parameters files (cbc_estimation.replay); the replay of a bag
itself is in tests/test_estimator_node.py."""

from pathlib import Path

import pytest

from cbc_estimation.imm import DEFAULT_MODES
from cbc_estimation.replay import estimator_settings, read_parameter_files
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
    assert settings.tracker_options == {"timeout_s": 1.0, "gate_probability": 0.9999, "merge_distance_m": 0.3}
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
