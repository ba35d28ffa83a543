"""A Fast DDS profile for the simulator with a shared-memory segment that holds one step's frames.

Why: Fast DDS sends same-host messages through a shared-memory segment of the *publishing*
process, 512 KiB unless a profile says otherwise (Fast DDS 2.14, the one ROS 2 Jazzy ships).
When a new message does not fit, it takes back the oldest buffers that no subscriber has
started to read, and those messages are lost without a word.  sim_node publishes every
robot's four camera frames of a step at once: with the cpu profile's 55 KiB frames, four
camera chains ask for 885 KiB.  On a loaded machine the subscribers' receive threads are
late, so the first robot's frames were overwritten by the last robots' (2026-12-20: in a
4-chain flocking run robot_1 lost a third of its frame sets, the others almost none;
`tests/test_dds_shared_memory.py` shows it with a stalled subscriber).

Fast DDS commits the whole segment in /dev/shm as soon as a process starts, so the segment is
raised for the simulator's process only (`cbc launch` passes it this profile), not for every
node in `config/fastdds_loopback.xml`: 4 MiB for each of a launch's 20-odd processes would
be 80 MiB of shared memory, more than a Docker container's default /dev/shm (64 MiB).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

from .camera import CameraRig
from .errors import ConfigError, InputError

FASTDDS_DEFAULT_SEGMENT_BYTES = 512 * 1024      # Fast DDS 2.14's SHM segment when none is set
IMAGE_OVERHEAD_BYTES = 1024                      # header, encoding and RTPS framing of one Image, bound
PROFILES_XMLNS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"
PROFILE_ENV_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def step_frames_bytes(rig: CameraRig, n_robots: int) -> int:
    """Bytes of one simulation step's camera frames (rgb8) for every robot: what sim_node
    publishes at once when every camera has a subscriber."""
    per_robot = sum(cam.width_px * cam.height_px * 3 + IMAGE_OVERHEAD_BYTES for cam in rig.cameras)
    return n_robots * per_robot


def sim_segment_bytes(frames_bytes: int) -> int:
    """Segment for a publisher of `frames_bytes` per step: two steps' worth (a lockstep
    re-send publishes a step's frames again while the first copies may still be held) plus
    1 MiB for the rest of its traffic, rounded up to whole MiB."""
    mib = 1024 * 1024
    return math.ceil((2 * frames_bytes + mib) / mib) * mib


def _tag(element: ET.Element) -> str:
    return element.tag.rsplit("}", 1)[-1]


def _read_profile(source: Path) -> ET.ElementTree:
    try:
        return ET.parse(source)
    except OSError as exc:
        raise InputError(source, None, f"cannot read the Fast DDS profile: {exc.strerror or exc}") from None
    except ET.ParseError as exc:
        raise InputError(source, None, f"not a Fast DDS XML profile: {exc}") from None


def _write_profile(tree: ET.ElementTree, comment: str, out: Path) -> Path:
    """Write `tree` to `out` (atomically) with `comment` first; return `out`."""
    tree.getroot().insert(0, ET.Comment(f" {comment} "))
    ET.indent(tree)
    ET.register_namespace("", PROFILES_XMLNS)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tree.write(tmp, encoding="UTF-8", xml_declaration=True)
    os.replace(tmp, out)
    return out


def with_shm_segment(source: Path, segment_bytes: int, out: Path) -> Path | None:
    """Write `source`'s Fast DDS profile to `out` with `segment_bytes` as the segment of every
    SHM transport descriptor, everything else kept as it is; return `out`, or None (nothing
    written) when the profile has no SHM transport descriptor, so no segment to size.

    Raises InputError naming `source` when it cannot be read or parsed."""
    source = Path(source)
    tree = _read_profile(source)
    shm = [d for d in tree.iter() if _tag(d) == "transport_descriptor"
           and any(_tag(c) == "type" and (c.text or "").strip() == "SHM" for c in d)]
    if not shm:
        return None
    for descriptor in shm:
        ns = descriptor.tag[:-len("transport_descriptor")]
        size = next((c for c in descriptor if _tag(c) == "segment_size"), None)
        if size is None:
            size = ET.SubElement(descriptor, f"{ns}segment_size")
        size.text = str(int(segment_bytes))
    return _write_profile(tree, f"{source} with segment_size {int(segment_bytes)} B for every SHM transport "
                                "(cbc_sim/dds_profile.py: room for the simulator's camera frames)", Path(out))


def _child(parent: ET.Element, name: str) -> ET.Element:
    """`parent`'s child element `name` (in the parent's namespace), made if missing."""
    found = next((c for c in parent if _tag(c) == name), None)
    if found is None:
        found = ET.SubElement(parent, parent.tag[:-len(_tag(parent))] + name)
    return found


def _set_duration(element: ET.Element, seconds: float) -> None:
    for c in list(element):
        element.remove(c)
    whole = math.floor(seconds)
    _child(element, "sec").text = str(whole)
    _child(element, "nanosec").text = str(int(round((seconds - whole) * 1e9)))


def with_participant_lease(source: Path, lease_s: float, out: Path) -> Path:
    """Write `source`'s Fast DDS profile to `out` with every participant's lease duration set
    to `lease_s` and its announcement period to a quarter of it (Fast DDS's defaults: 20 s and
    3 s).  The lease is how long other participants keep this one without hearing from it, and
    how often each of them checks every remote participant's liveliness (`cbc bench teardown`
    varies it: that check is one side of the Fast DDS 2.14 teardown deadlock).

    Raises InputError naming `source` when it cannot be read or parsed or has no participant
    profile, ConfigError for a lease that is not a finite number of seconds > 0."""
    if not (0 < lease_s < math.inf):
        raise ConfigError("lease_s", lease_s, "a finite number of seconds > 0")
    source = Path(source)
    tree = _read_profile(source)
    participants = [e for e in tree.iter() if _tag(e) == "participant"]
    if not participants:
        raise InputError(source, "participant", "no participant profile to set the lease of")
    for participant in participants:
        discovery = _child(_child(_child(participant, "rtps"), "builtin"), "discovery_config")
        _set_duration(_child(discovery, "leaseDuration"), lease_s)
        _set_duration(_child(discovery, "leaseAnnouncement"), lease_s / 4)
    return _write_profile(tree, f"{source} with a participant lease of {lease_s:g} s, announced every "
                                f"{lease_s / 4:g} s (cbc_sim/dds_profile.py)", Path(out))


def selected_profile(environ: Mapping[str, str]) -> Path | None:
    """The Fast DDS profile file `environ` selects (FASTRTPS_ / FASTDDS_DEFAULT_PROFILES_FILE),
    or None when it selects none (Fast DDS's built-in settings)."""
    source = next((environ[v] for v in PROFILE_ENV_VARS if environ.get(v)), None)
    return None if source is None else Path(source)


def sim_profile_env(rig: CameraRig, n_robots: int, out_dir: Path, environ: Mapping[str, str]) -> dict:
    """Environment overrides that give sim_node a segment for `n_robots` robots' frames: the
    profile that `environ` selects, rewritten into `out_dir/fastdds_sim.xml`.  {} when `environ`
    selects no profile file (Fast DDS's built-in transports: this function does not choose
    transports for a deployment that set none) or the profile has no SHM transport."""
    source = selected_profile(environ)
    if source is None:
        return {}
    out = with_shm_segment(source, sim_segment_bytes(step_frames_bytes(rig, n_robots)),
                           Path(out_dir) / "fastdds_sim.xml")
    return {} if out is None else {v: str(out) for v in PROFILE_ENV_VARS}
