"""Record the expert swarm into a bag offline (no DDS, deterministic, faster than real time).

The bag holds the same topics a live `sim_node` run publishes (see sim_world), with
bag timestamps equal to sim time.
"""

from __future__ import annotations

from pathlib import Path

from .bag import BagWriter
from .camera import load_rig
from .errors import ConfigError, require_range
from .params import SimParams
from .render import RenderOptions
from .sim_world import SimWorld, checked_camera_delays


def record_expert_bag(out: Path, params: SimParams, duration_s: float, seed: int = 0, profile: str = "cpu",
                      frame_rate_hz: float = 5.0, noise_std: float = 0.0, randomize: bool = False,
                      overwrite: bool = False, progress: bool = True, camera_file: Path | None = None,
                      push_std_mps: float = 0.0, push_time_s: float = 1.0,
                      camera_delays_ms: list | None = None) -> Path:
    """camera_delays_ms: free-running cameras, each camera's frames captured that long before the
    step's time (sim_world), one per camera or one for all, ms."""
    params.validate()
    require_range("--duration", duration_s, 0.0, lo_open=True)
    require_range("--frame-rate", frame_rate_hz, 0.0, 1.0 / params.dt_s)
    frame_every = 0 if frame_rate_hz == 0 else max(1, int(round(1.0 / (frame_rate_hz * params.dt_s))))
    rig = load_rig(camera_file, profile) if frame_every else None
    if out.exists() and not overwrite:
        raise ConfigError("--out", str(out), "a bag path that does not exist yet (or pass --overwrite)")
    delays_s = None if rig is None else checked_camera_delays(camera_delays_ms, len(rig.cameras), params.dt_s,
                                                              "--camera-delays-ms", "ms")
    world = SimWorld(params, seed, rig, RenderOptions(randomize=randomize, noise_std=noise_std), frame_every or 1,
                     push_std_mps, push_time_s, delays_s)
    n_steps = int(round(duration_s / params.dt_s))
    from tqdm import tqdm
    with BagWriter(out, overwrite=overwrite) as bag:
        for _ in tqdm(range(n_steps + 1), desc="recording", unit="step", disable=not progress, dynamic_ncols=True):
            outputs = world.outputs()
            for topic, msg in outputs.state + outputs.images:
                bag.write_msg(topic, world.stamp_ns, msg)
            world.step()
    return out
