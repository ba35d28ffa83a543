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

A robot's four camera frames become one panorama by the stitcher's own rule over their header
stamps (frame_sync.FrameSync: the simulator's frames share a stamp, free-running cameras' do
not), stamped with the newest frame's stamp.  Each neighbour is drawn where it was when the
camera whose columns show it captured its frame: the poses come from the ground truth at that
camera's stamp (linear between its messages, which may come at any rate: the simulator's
steps, motion capture), so a turning robot's labels lie on the robots in every camera.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from cbc_sim.bag import open_bag, read_messages, require_topics
from cbc_sim.camera import load_rig, rig_profiles, subtended_angle_rad
from cbc_sim.dataset import write_npz
from cbc_sim.errors import ConfigError, InputError
from cbc_sim.kinematics import rotate
from cbc_sim.params import RobotParams
from cbc_sim.ros_convert import graph_arrays, image_array, stamp_to_ns
from cbc_sim.truth import GROUND_TRUTH, TruthSeries, read_truth

from .frame_sync import FrameSync
from .stitch import Stitcher, sides_capture_stamps_ns

GRAPH_TOPIC = "/swarm/inferred_graph"
MAX_TRUTH_GAP_S = 0.1         # ground-truth messages further apart around a frame: frame skipped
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


def panorama_sets(reader, image_topics: list) -> list:
    """[(robot id, panorama stamp ns, [camera frame messages], [their stamps ns])] in bag order: each
    robot's camera frames grouped as stitcher_node groups them (FrameSync over the header stamps,
    without its wall-clock wait for a late frame, which has no meaning offline); a set made
    again with the same stamp (lockstep's re-send) is left out."""
    latest, syncs, last_stamp, out = {}, {}, {}, []
    n_cameras = 1 + max(int(IMAGE.match(t).group(2)) for t in image_topics)
    for topic, _, msg in read_messages(reader, image_topics):
        i, k = (int(x) for x in IMAGE.match(topic).groups())
        latest.setdefault(i, [None] * n_cameras)[k] = msg
        sync = syncs.setdefault(i, FrameSync(n_cameras, wait_s=0.0, max_frame_age_s=0.2))
        stamp_ns = sync.add(k, stamp_to_ns(msg.header.stamp), 0.0)
        if stamp_ns is not None and stamp_ns != last_stamp.get(i):
            last_stamp[i] = stamp_ns
            out.append((i, stamp_ns, list(latest[i]), list(sync.stamps_ns)))
    return out


def neighbour_centres(rig, truth: TruthSeries, me: int, neighbours: np.ndarray, camera_stamps_ns: list,
                      panorama_stamp_ns: int, robot: RobotParams) -> list | None:
    """project_neighbours of robot index `me`'s neighbours, each at its capture time as the
    detector stamps its box (stitch.sides_capture_stamps_ns: the mean of the stamps of the
    cameras its two sides lie in, where it is at the panorama's stamp); None when the truth has
    no pose then."""
    now = truth.at(panorama_stamp_ns, MAX_TRUTH_GAP_S)
    if now is None:
        return None
    centres = []
    for j in neighbours:
        rel = rotate(now[0][j] - now[0][me], -now[1][me])
        azimuth = np.arctan2(rel[1], rel[0])
        half_width = float(subtended_angle_rad(np.linalg.norm(rel), robot.diameter_m)) / 2
        left, right = (np.array([[np.cos(azimuth + s * half_width), np.sin(azimuth + s * half_width), 0.0]])
                       for s in (1, -1))
        then = truth.at(int(sides_capture_stamps_ns(rig, left, right, camera_stamps_ns)[0]), MAX_TRUTH_GAP_S)
        if then is None:
            return None
        centres += project_neighbours(rig, then[0][me], then[1][me], then[0][j], robot)
    return centres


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
    try:
        truth = read_truth(reader, bag)
        sets = panorama_sets(reader, image_topics)
    finally:
        reader.close()
    if not sets:
        raise InputError(bag, "frames", "no complete set of a robot's camera frames")
    m0 = sets[0][2][0]
    rig = frame_rig(m0.width, m0.height)
    stitcher = Stitcher(rig)
    robot = RobotParams()
    h, w = rig.attention_size
    idx = {int(r): n for n, r in enumerate(truth.ids)}
    out_frames, heat_g, heat_t, robots, stamps, n_g, n_t = [], [], [], [], [], [], []
    from tqdm import tqdm
    for i, t, cams, camera_stamps in tqdm(sorted(sets, key=lambda s: (s[1], s[0])), desc="labels",
                                          disable=not progress, dynamic_ncols=True):
        if len(cams) != len(rig.cameras) or i not in idx:
            continue
        me = idx[i]
        adj = truth.graph_at(t)
        truth_nb = np.nonzero(adj[me])[0] if adj is not None else np.array([], int)
        if graphs:
            g_ids, g_edges = graphs[graph_times[max(0, np.searchsorted(graph_times, t, side="right") - 1)]]
            gi = {int(r): n for n, r in enumerate(g_ids)}
            graph_nb = np.array([idx[int(g_ids[j])] for j in np.nonzero(g_edges[gi[i]])[0]], int) \
                if g_edges is not None and i in gi else np.array([], int)
        else:
            graph_nb = truth_nb
        centres = [neighbour_centres(rig, truth, me, nb, camera_stamps, t, robot) for nb in (graph_nb, truth_nb)]
        if any(c is None for c in centres):
            continue                          # no ground truth around this panorama's frames
        imgs = [image_array(cams[k], (rig.cameras[k].height_px, rig.cameras[k].width_px), "rgb8")
                for k in range(len(rig.cameras))]
        _, att = stitcher.stitch(imgs)
        for nb, c, store, counts in ((graph_nb, centres[0], heat_g, n_g), (truth_nb, centres[1], heat_t, n_t)):
            store.append(gaussian_heatmap((h, w), c, lam).astype(np.float16))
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
