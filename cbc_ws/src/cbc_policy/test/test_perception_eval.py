"""Perception-mode metrics from a recorded bag: exact on an expert run, refused on a broken one."""

import numpy as np
import pytest

from cbc_sim.bag import BagWriter, open_bag
from cbc_sim.errors import InputError
from cbc_sim.params import SimParams
from cbc_sim.record import record_expert_bag
from cbc_policy.perception_eval import episode_metrics


def two_groups() -> SimParams:
    p = SimParams()
    p.scenario.name = "two_groups"
    return p


@pytest.fixture(scope="module")
def expert_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "expert"
    record_expert_bag(path, two_groups(), 4.0, seed=3, frame_rate_hz=0.0, progress=False)
    return path


def test_an_expert_run_has_no_action_or_trajectory_error(expert_bag):
    m = episode_metrics(expert_bag, two_groups(), seed=3)
    assert m["ae"] < 1e-9 and m["te"] < 1e-9          # the applied commands are the expert's
    assert 0.3 < m["amd"] < 3.0 and not m["diverged"]
    assert len(m["group_distance"]) == 121
    # Another seed is another world: the followers are elsewhere.
    assert episode_metrics(expert_bag, two_groups(), seed=4)["te"] > 0.1


def test_a_bag_with_a_lost_step_is_refused(expert_bag, tmp_path):
    reader = open_bag(expert_bag)
    conns = [c for c in reader.connections if c.topic == "/swarm/ground_truth"]
    with BagWriter(tmp_path / "gappy") as out:
        for k, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            if k != 40:
                out.write_raw(conn.topic, conn.msgtype, t, raw)
    reader.close()
    with pytest.raises(InputError, match="/swarm/ground_truth.*not one message per sim step"):
        episode_metrics(tmp_path / "gappy", two_groups(), seed=3)
    with pytest.raises(InputError, match="bag not found"):
        episode_metrics(tmp_path / "missing", two_groups(), seed=3)
