"""Attention labels from recorded bags: where in its panorama each robot should look.

For every robot i and camera frame of an expert bag, and every neighbour j that the
interaction graph says i takes into account at that time, j's centre is projected into
i's attention-input panorama (cbc_sim.camera.Panorama, scaled to the attention input)
and a Gaussian is drawn there whose kernel size is

    s = lambda / d    (attention-input pixels; d = distance i-j in m, lambda = 20 px m)

the Gaussian's sigma being s / 6 (the kernel spans +-3 sigma), so nearer robots get
larger blobs; overlapping blobs take the maximum.  A neighbour near the seam is also
drawn in the wrap columns.  Labels are written twice, from the GVAE graph
(/swarm/inferred_graph of the graph bag) and from the true graph of the ground truth,
together with the stitched frames, as one .npz training set:

  frames      uint8 [M, h, w, 3]   attention-net inputs
  heat_graph  float16 [M, h, w]    labels from the given graph (GVAE)
  heat_truth  float16 [M, h, w]    labels from the true graph
  robot int [M], stamp_ns int64 [M], n_graph / n_truth int [M] (neighbours drawn)
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from cbc_sim.bag import open_bag, read_messages, require_topics
from cbc_sim.camera import load_rig, rig_profiles
from cbc_sim.dataset import write_npz
from cbc_sim.errors import ConfigError, InputError
from cbc_sim.kinematics import rotate
from cbc_sim.params import RobotParams
from cbc_sim.ros_convert import graph_arrays, image_array, stamp_to_ns, swarm_state_arrays

from .stitch import Stitcher

GROUND_TRUTH = "/swarm/ground_truth"
GRAPH_TOPIC = "/swarm/inferred_graph"
IMAGE = re.compile(r"^/robot_(\d+)/camera_(\d+)/image_raw$")


def gaussian_heatmap(shape: tuple, centers: list, lam: float = 20.0) -> np.ndarray:
    """Max of Gaussians; centers = [(u, v, distance_m)] in heatmap pixels."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    heat = np.zeros(shape, np.float32)
    for u, v, d in centers:
        sigma = max(lam / max(d, 1e-3) / 6.0, 0.5)
        heat = np.maximum(heat, np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma ** 2)))
    return heat


def project_neighbours(rig, observer_xy, observer_yaw, others_xy, robot: RobotParams) -> list:
    """[(u, v, d)] in attention-input pixels of robot centres (plus wrap copies)."""
    pano = rig.panorama
    h, w = rig.attention_size
    sx, sy = pano.width_px / w, pano.height_px / h
    out = []
    for p in np.asarray(others_xy, float).reshape(-1, 2):
        rel = rotate(p - observer_xy, -observer_yaw)
        d = float(np.linalg.norm(rel))
        u, v = pano.pixel(np.array([rel[0], rel[1], robot.height_m / 2 - rig.camera_height_m]))
        for du in (0.0, -pano.width_core_px, pano.width_core_px):
            uu = float(u) + du
            if 0 <= uu < pano.width_px:
                out.append((uu / sx, float(v) / sy, d))
    return out


def frame_rig(width: int, height: int, camera_file=None):
    for name in rig_profiles(camera_file):
        rig = load_rig(camera_file, name)
        if (rig.cameras[0].width_px, rig.cameras[0].height_px) == (width, height):
            return rig
    raise InputError("camera frames", "size", f"{width}x{height} matches no camera profile")


def make_labels(bag: Path, graph_bag: Path | None, out: Path, lam: float = 20.0, overwrite: bool = False,
                progress: bool = True) -> dict:
    if out.exists() and not overwrite:
        raise ConfigError("--out", str(out), "a path that does not exist yet (or pass --overwrite)")
    reader = open_bag(bag)
    topics = {c.topic for c in reader.connections}
    image_topics = sorted(t for t in topics if IMAGE.match(t))
    missing = [] if GROUND_TRUTH in topics else [f"{GROUND_TRUTH} (robot poses and the true graph)"]
    if not image_topics:
        missing.append("/robot_<i>/camera_<k>/image_raw (camera frames)")
    if missing:
        reader.close()
        raise InputError(bag, "topics", f"missing {'; '.join(missing)} (the bag has: {', '.join(sorted(topics))})")
    graphs = {}
    if graph_bag is not None:
        greader = open_bag(graph_bag)
        require_topics(greader, graph_bag, {GRAPH_TOPIC: "the inferred graph (cbc gvae infer)"})
        for _, t, msg in read_messages(greader, [GRAPH_TOPIC]):
            ids, _, edges = graph_arrays(msg)
            graphs[t] = (ids, edges)
        greader.close()
    graph_times = np.array(sorted(graphs)) if graphs else None
    states = {}
    for _, t, msg in read_messages(reader, [GROUND_TRUTH]):
        states[t] = swarm_state_arrays(msg)
    frames = {}
    for topic, t, msg in read_messages(reader, image_topics):
        i, k = (int(x) for x in IMAGE.match(topic).groups())
        frames.setdefault((t, i), {})[k] = msg
    reader.close()
    first = next(iter(frames.values()))
    m0 = next(iter(first.values()))
    rig = frame_rig(m0.width, m0.height)
    stitcher = Stitcher(rig)
    robot = RobotParams()
    h, w = rig.attention_size
    out_frames, heat_g, heat_t, robots, stamps, n_g, n_t = [], [], [], [], [], [], []
    from tqdm import tqdm
    for (t, i), cams in tqdm(sorted(frames.items()), desc="labels", disable=not progress, dynamic_ncols=True):
        if len(cams) != len(rig.cameras) or t not in states:
            continue
        st = states[t]
        idx = {int(r): n for n, r in enumerate(st["ids"])}
        imgs = [image_array(cams[k], (rig.cameras[k].height_px, rig.cameras[k].width_px), "rgb8")
                for k in range(len(rig.cameras))]
        _, att = stitcher.stitch(imgs)
        me = idx[i]
        truth_nb = np.nonzero(st["adj"][me])[0] if st["adj"] is not None else np.array([], int)
        if graphs:
            g_ids, g_edges = graphs[graph_times[max(0, np.searchsorted(graph_times, t, side="right") - 1)]]
            gi = {int(r): n for n, r in enumerate(g_ids)}
            graph_nb = np.array([idx[int(g_ids[j])] for j in np.nonzero(g_edges[gi[i]])[0]], int) \
                if g_edges is not None and i in gi else np.array([], int)
        else:
            graph_nb = truth_nb
        for nb, store, counts in ((graph_nb, heat_g, n_g), (truth_nb, heat_t, n_t)):
            centers = project_neighbours(rig, st["pos"][me], st["yaw"][me], st["pos"][nb], robot) if len(nb) else []
            store.append(gaussian_heatmap((h, w), centers, lam).astype(np.float16))
            counts.append(len(nb))
        out_frames.append(att)
        robots.append(i)
        stamps.append(t)
    if not out_frames:
        raise InputError(bag, "frames", "no time with all four camera frames of a robot and its ground truth")
    out.mkdir(parents=True, exist_ok=overwrite)
    arrays = {"frames": np.stack(out_frames), "heat_graph": np.stack(heat_g), "heat_truth": np.stack(heat_t),
              "robot": np.array(robots), "stamp_ns": np.array(stamps, np.int64), "n_graph": np.array(n_g),
              "n_truth": np.array(n_t), "lambda_px_m": np.float64(lam), "profile": np.array(rig.profile)}
    write_npz(out / "labels.npz", arrays)
    return {"samples": len(out_frames), "profile": rig.profile, "with_graph_neighbours": int(np.sum(np.array(n_g) > 0)),
            "graph_source": str(graph_bag) if graph_bag else "truth"}
