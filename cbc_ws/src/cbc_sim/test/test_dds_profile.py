"""The simulator's Fast DDS profile: segment sizing and the rewrite of a profile file."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from cbc_sim.camera import load_rig
from cbc_sim.dds_profile import (IMAGE_OVERHEAD_BYTES, PROFILE_ENV_VARS, sim_profile_env, sim_segment_bytes,
                                 step_frames_bytes, with_participant_lease, with_shm_segment)
from cbc_sim.errors import ConfigError, InputError

NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"
PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- a comment -->
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm</transport_id>
      <type>SHM</type>
      {segment}
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="p" is_default_profile="true">
    <rtps><useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
"""


def segments(path) -> dict:
    root = ET.parse(path).getroot()
    return {d.findtext(f"{NS}transport_id"): d.findtext(f"{NS}segment_size") for d in root.iter(f"{NS}transport_descriptor")}


def test_a_steps_frames_are_every_robots_four_rgb8_images():
    rig = load_rig(None, "cpu")
    assert len(rig.cameras) == 4
    assert step_frames_bytes(rig, 5) == 5 * 4 * (192 * 96 * 3 + IMAGE_OVERHEAD_BYTES)


@pytest.mark.parametrize("frames_bytes, segment_mib", [(0, 1), (1, 2), (1_126_400, 4), (2 * 1024 * 1024, 5)])
def test_the_segment_holds_two_steps_and_a_mebibyte_in_whole_mebibytes(frames_bytes, segment_mib):
    assert sim_segment_bytes(frames_bytes) == segment_mib * 1024 * 1024


@pytest.mark.parametrize("segment", ["", "<segment_size>524288</segment_size>"])
def test_the_shm_segment_is_set_and_the_rest_kept(tmp_path, segment):
    src = tmp_path / "in.xml"
    src.write_text(PROFILE.format(segment=segment))
    out = with_shm_segment(src, 4194304, tmp_path / "run" / "sim.xml")
    assert out == tmp_path / "run" / "sim.xml"
    assert segments(out) == {"shm": "4194304", "udp": None}
    root = ET.parse(out).getroot()
    assert root.find(f"{NS}participant").get("is_default_profile") == "true"
    assert [a.text for a in root.iter(f"{NS}address")] == ["127.0.0.1"]
    assert segments(src)["shm"] == ("524288" if segment else None), "the source profile was changed"


def test_a_profile_without_shared_memory_is_left_alone(tmp_path):
    src = tmp_path / "udp_only.xml"
    src.write_text(PROFILE.format(segment="").replace("<type>SHM</type>", "<type>UDPv6</type>"))
    assert with_shm_segment(src, 4194304, tmp_path / "sim.xml") is None
    assert not (tmp_path / "sim.xml").exists()
    assert sim_profile_env(load_rig(), 5, tmp_path, {PROFILE_ENV_VARS[1]: str(src)}) == {}


@pytest.mark.parametrize("text, problem", [(None, "cannot read the Fast DDS profile"),
                                           ("<profiles><transport_descriptors>", "not a Fast DDS XML profile")])
def test_an_unreadable_profile_is_named(tmp_path, text, problem):
    src = tmp_path / "broken.xml"
    if text is not None:
        src.write_text(text)
    with pytest.raises(InputError, match=problem) as err:
        with_shm_segment(src, 4194304, tmp_path / "sim.xml")
    assert str(src) in str(err.value)
    assert not (tmp_path / "sim.xml").exists()


def test_the_environments_profile_is_the_one_rewritten(tmp_path):
    src = tmp_path / "in.xml"
    src.write_text(PROFILE.format(segment=""))
    assert sim_profile_env(load_rig(), 9, tmp_path / "run", {}) == {}, "no profile selected: none written"
    for var in PROFILE_ENV_VARS:
        env = sim_profile_env(load_rig(), 9, tmp_path / "run", {var: str(src)})
        out = tmp_path / "run" / "fastdds_sim.xml"
        assert env == {v: str(out) for v in PROFILE_ENV_VARS}
        assert int(segments(out)["shm"]) == sim_segment_bytes(step_frames_bytes(load_rig(), 9))


def durations(path) -> list:
    """(lease, announcement) of every participant, each as (sec, nanosec) text."""
    root = ET.parse(path).getroot()
    return [tuple((d.findtext(f"{NS}{tag}/{NS}sec"), d.findtext(f"{NS}{tag}/{NS}nanosec"))
                  for tag in ("leaseDuration", "leaseAnnouncement"))
            for d in root.iter(f"{NS}discovery_config")]


@pytest.mark.parametrize("discovery", ["", "<builtin><discovery_config><leaseDuration><sec>20</sec></leaseDuration>"
                                           "</discovery_config></builtin>"])
def test_the_participant_lease_is_set_with_a_quarter_of_it_as_announcement_and_the_rest_kept(tmp_path, discovery):
    src = tmp_path / "in.xml"
    src.write_text(PROFILE.format(segment="").replace("</rtps>", discovery + "</rtps>"))
    out = with_participant_lease(src, 2.5, tmp_path / "lease.xml")
    assert durations(out) == [(("2", "500000000"), ("0", "625000000"))]
    root = ET.parse(out).getroot()
    assert root.findtext(f"{NS}participant/{NS}rtps/{NS}useBuiltinTransports") == "false"
    assert segments(out) == segments(src)
    assert durations(src) == ([(("20", None), (None, None))] if discovery else []), "the source profile was changed"


def test_a_bad_lease_or_a_profile_without_participant_is_refused_and_nothing_written(tmp_path):
    src = tmp_path / "in.xml"
    src.write_text(PROFILE.format(segment=""))
    for lease in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="lease_s"):
            with_participant_lease(src, lease, tmp_path / "lease.xml")
    src.write_text(PROFILE.format(segment="").split("<participant")[0] + "</profiles>")
    with pytest.raises(InputError, match="participant") as err:
        with_participant_lease(src, 1.0, tmp_path / "lease.xml")
    assert str(src) in str(err.value)
    with pytest.raises(InputError, match="cannot read"):
        with_participant_lease(tmp_path / "missing.xml", 1.0, tmp_path / "lease.xml")
    assert not (tmp_path / "lease.xml").exists()
