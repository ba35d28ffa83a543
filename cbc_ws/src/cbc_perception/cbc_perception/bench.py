"""`cbc bench perception`: per-module latency and attention selection quality.

Latency (onnxruntime, this CPU): stitching 4 frames, detection and attention at the
paper's shapes (4 x 320x640 cameras, 320x2112 panorama, attention 48x416) and at the
cpu profile's, median and p95 over repeats, next to the paper's Jetson Xavier NX
figures (stitch 4.3 ms, detection 10.9 ms, attention 14.4 ms).  The paper-profile nets
are timed with untrained weights (latency does not depend on the weights).  FLOPs of
each net (2 x MACs of its convolutions) are compared with the measured fp32 matmul
ceiling of this machine.

Frame sync: the stitcher's rule of when to make a panorama (frame_sync.FrameSync) against the
rule it replaced (wait for four equal stamps, else `wait_s`), on simulated arrivals of four
free-running 30-Hz cameras at random phases, each frame delivered 5-9 ms after its stamp:
panoramas per second and how far apart the frames of one panorama are, ideal and with stamp
jitter and lost frames.  It simulates the arrivals, not the node's executor.

Selection (per profile, `--selection PROFILE DETECTOR ATTENTION BAG GRAPH`: that
profile's trained models and a held-out expert bag recorded with its cameras, with the
bag's graph): for every follower frame, the detections the attention selects are
matched to robots (the robot whose projected centre lies in the box) and compared with
the neighbours of the true graph and of the GVAE graph: precision and recall of
"selected" against "interacting".  Each model's training budget (read from the
train.json / eval.json beside it, or models/MANIFEST.json) is written beside the rows,
since a profile trained on less is not the profile at its best.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.camera import load_rig
from cbc_sim.errors import ConfigError
from cbc_sim.results import results_dir, write_results

from .frame_sync import FrameSync

PAPER_MS = {"stitch": 4.3, "detect": 10.9, "attention": 14.4}


def timeit(fn, repeats: int) -> tuple[float, float]:
    fn()
    ms = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ms.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def conv_flops(net, shape) -> float:
    """2 x multiply-accumulates of every Conv2d for one input of `shape` (forward hooks)."""
    import torch
    total = [0.0]

    def hook(mod, inp, out):
        k = mod.kernel_size[0] * mod.kernel_size[1] * (mod.in_channels // mod.groups)
        total[0] += 2.0 * k * out.numel()

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        net.eval()(torch.zeros(1, *shape))
    for h in hs:
        h.remove()
    return total[0]


def matmul_ceiling_gflops(threads: int) -> float:
    """Peak fp32 matmul rate of this CPU with `threads` threads, GFLOP/s: the best single
    run of large square products (a ceiling, so the fastest run, not the median)."""
    import time

    import torch
    torch.set_num_threads(threads)
    best = 0.0
    for n in (1024, 2048):
        a, b = torch.randn(n, n), torch.randn(n, n)
        for _ in range(3):
            a @ b                                   # warm-up: thread pool, caches, clocks
        for _ in range(10):
            t0 = time.perf_counter()
            a @ b
            best = max(best, 2 * n ** 3 / (time.perf_counter() - t0) / 1e9)
    return best


def export_untrained(kind: str, profile: str, out: Path) -> tuple[Path, float]:
    import json

    from .attention import AttentionConfig, build_unet
    from .detector import DetectorConfig, build_net
    from .onnx_runtime import export_onnx
    if kind == "detector":
        cfg = DetectorConfig.profile(profile)
        net, shape = build_net(cfg), (3, cfg.input_height, cfg.input_width)
    else:
        cfg = AttentionConfig.profile(profile)
        net, shape = build_unet(cfg), (3, cfg.input_height, cfg.input_width)
    path = export_onnx(net, shape, out / f"{kind}_{profile}_untrained.onnx", "out",
                       {"cbc_model": kind, "config": json.dumps(cfg.to_dict())})
    return path, conv_flops(net, shape)


def latency(profile: str, threads: int, repeats: int, out: Path) -> list:
    from cbc_sim.params import RobotParams
    from cbc_sim.render import Renderer

    from .onnx_runtime import OnnxModel
    from .stitch import Stitcher
    rig = load_rig(None, profile)
    frames, _, _ = Renderer(rig, RobotParams()).render(np.zeros(2), 0.0, np.array([[1.0, 0.2], [-1.0, 1.0]]))
    st = Stitcher(rig)
    rows = []
    med, p95 = timeit(lambda: st.stitch(list(frames)), repeats)
    rows.append(("stitch", f"4 x {rig.cameras[0].height_px}x{rig.cameras[0].width_px}", med, p95, None))
    for kind in ("detector", "attention"):
        path, flops = export_untrained(kind, profile, out)
        model = OnnxModel(path, threads)
        x = np.random.default_rng(0).uniform(0, 255, [d if isinstance(d, int) else 1 for d in model.input_shape]).astype(np.float32)
        med, p95 = timeit(lambda: model(x), repeats)
        rows.append(("detect" if kind == "detector" else "attention", "x".join(str(d) for d in model.input_shape[1:]),
                     med, p95, flops))
    return rows


def selection(detector: Path, attention: Path, bag: Path, graph_bag: Path) -> dict:
    """Selection precision / recall against the true and the GVAE graph on a held-out bag."""
    from cbc_sim.bag import open_bag, read_messages
    from cbc_sim.params import RobotParams
    from cbc_sim.ros_convert import graph_arrays, image_array, swarm_state_arrays

    from .attention import OnnxAttention, box_attention
    from .detector_cli import OnnxDetector
    from .labels import IMAGE, frame_rig, project_neighbours
    from .stitch import Stitcher
    det, att = OnnxDetector(detector), OnnxAttention(attention)
    reader = open_bag(bag)
    states = {t: swarm_state_arrays(m) for _, t, m in read_messages(reader, ["/swarm/ground_truth"])}
    frames = {}
    topics = [c.topic for c in reader.connections if IMAGE.match(c.topic)]
    for topic, t, msg in read_messages(reader, topics):
        i, k = (int(x) for x in IMAGE.match(topic).groups())
        frames.setdefault((t, i), {})[k] = msg
    reader.close()
    graphs = {t: graph_arrays(m)[2] for _, t, m in read_messages(open_bag(graph_bag), ["/swarm/inferred_graph"])}
    gtimes = np.array(sorted(graphs))
    first = next(iter(next(iter(frames.values())).values()))
    rig = frame_rig(first.width, first.height)
    stitcher = Stitcher(rig)
    counts = {"truth": [0, 0, 0], "gvae": [0, 0, 0]}         # tp, fp, fn
    for (t, i), cams in sorted(frames.items()):
        st = states.get(t)
        if st is None or st["adj"] is None or not st["adj"][i].any():
            continue                                           # followers only
        imgs = [image_array(cams[k]) for k in range(len(rig.cameras))]
        pano, small = stitcher.stitch(imgs)
        boxes, _ = det.detect(pano)
        amap = att(small)
        keep = box_attention(amap, boxes, pano.shape[:2]) >= 0.3 if len(boxes) else np.zeros(0, bool)
        sx = rig.panorama.width_px / rig.attention_size[1]
        sy = rig.panorama.height_px / rig.attention_size[0]
        # Each other robot's projected centre (and wrap copies), in panorama pixels.
        centres = {j: [(u * sx, v * sy) for u, v, _ in project_neighbours(rig, st["pos"][i], st["yaw"][i],
                                                                         st["pos"][[j]], RobotParams())]
                   for j in range(len(st["ids"])) if j != i}
        selected = {j for b in boxes[keep] for j, cs in centres.items()
                    if any(b[0] <= u <= b[2] and b[1] <= v <= b[3] for u, v in cs)}
        g = graphs[gtimes[max(0, np.searchsorted(gtimes, t, side="right") - 1)]]
        for name, nb in (("truth", set(np.nonzero(st["adj"][i])[0])), ("gvae", set(np.nonzero(g[i])[0]) if g is not None else set())):
            c = counts[name]
            c[0] += len(selected & nb)
            c[1] += len(selected - nb)
            c[2] += len(nb - selected)
    out = {}
    for name, (tp, fp, fn) in counts.items():
        out[name] = {"precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1), "tp": tp, "fp": fp, "fn": fn}
    return out


def training_budget(model: Path) -> str:
    """What a trained model cost, from the files its training wrote beside it (or the
    manifest of the committed models): data, epochs, seconds, quality; "" if unknown."""
    import json
    for name in ("eval.json", "train.json"):
        f = model.parent / name
        if f.is_file():
            m = json.loads(f.read_text())
            data = (f"{m['train_scenes']} scenes" if "train_scenes" in m
                    else f"{m['train_frames']} frames" if "train_frames" in m else "")
            secs = m.get("train_seconds", m.get("seconds"))
            quality = (f"mAP@0.5 {m['map50']:.3f}" if "map50" in m
                       else f"val KL {m['val_kl']:.4f}" if "val_kl" in m else "")
            return ", ".join(x for x in (data, f"{m.get('epochs')} epochs",
                                         f"{secs:.0f} s" if secs else "", quality) if x)
    manifest = model.parent / "MANIFEST.json"
    if manifest.is_file():
        entry = json.loads(manifest.read_text())["models"].get(model.name)
        if entry:
            quality = ", ".join(f"{k} {v:.4g}" for k, v in entry.get("quality", {}).items())
            made_by = "; ".join(f"`{c}`" for c in entry["commands"])       # e.g. train, then calibrate
            return made_by + (f", {quality}" if quality else "")
    return ""


class EqualStampsRule(FrameSync):
    """The stitcher's rule until 2026-12-21, for the frame-sync rows: a panorama when all four
    frames share the newest stamp, else (FrameSync's late path) `wait_s` after the first newer
    frame."""

    def complete(self) -> bool:
        return all(s == max(self.stamps_ns) for s in self.stamps_ns)


def free_running_arrivals(rng, n_cameras: int = 4, rate_hz: float = 30.0, duration_s: float = 10.0,
                          jitter_s: float = 0.0, lost: float = 0.0) -> list:
    """[(arrival wall time s, camera, stamp ns)] in arrival order: cameras at random phases,
    each frame delivered 5-9 ms after its true time, its stamp off by N(0, jitter_s), a share
    `lost` of the frames never arriving."""
    period_s, events = 1.0 / rate_hz, []
    for camera, phase_s in enumerate(rng.uniform(0.0, period_s, n_cameras)):
        for i in range(int(duration_s * rate_hz)):
            t_s = phase_s + i * period_s
            arrival_s, stamp_ns = t_s + 0.005 + rng.uniform(0.0, 0.004), int((t_s + rng.normal(0.0, jitter_s)) * 1e9)
            if rng.uniform() >= lost:
                events.append((arrival_s, camera, stamp_ns))
    return sorted(events)


def panorama_rate(make_rule, events: list, duration_s: float, wait_s: float = 0.05, max_frame_age_s: float = 0.2,
                  check_period_s: float = 0.01) -> tuple[float, list]:
    """(panoramas per second, [ms between the oldest and newest frame of each]) of a rule on
    arrivals, its late check run every check_period_s as stitcher_node's timer does."""
    rule, latest, spreads_ms, check_s = make_rule(4, wait_s, max_frame_age_s), {}, [], 0.0

    def made(stamp_ns):
        if stamp_ns is not None:
            spreads_ms.append((max(latest.values()) - min(latest.values())) / 1e6)

    for arrival_s, camera, stamp_ns in events:
        while check_s <= arrival_s:
            made(rule.check_late(check_s)[0])
            check_s += check_period_s
        latest[camera] = stamp_ns
        made(rule.add(camera, stamp_ns, arrival_s))
    return len(spreads_ms) / duration_s, spreads_ms


def frame_sync_rows(runs: int = 20, duration_s: float = 10.0) -> tuple[list, dict]:
    """The frame-sync table: each rule on the same simulated arrivals, `runs` runs per condition."""
    rows, figures = [], {}
    for condition, jitter_s, lost in (("ideal", 0.0, 0.0), ("1 ms stamp jitter, 2% lost", 0.001, 0.02),
                                      ("1 ms stamp jitter, 10% lost", 0.001, 0.10)):
        for name, rule in (("equal stamps, else wait_s (until 2026-12-21)", EqualStampsRule),
                           ("FrameSync", FrameSync)):
            rng = np.random.default_rng(0)              # the same arrivals for both rules
            rates, spreads = [], []
            for _ in range(runs):
                rate, spread = panorama_rate(rule, free_running_arrivals(rng, duration_s=duration_s, jitter_s=jitter_s,
                                                                         lost=lost), duration_s)
                rates.append(rate)
                spreads += spread
            rows.append([condition, name, float(np.mean(rates)), float(np.min(rates)), float(np.mean(spreads)),
                         float(np.max(spreads))])
            figures[f"{condition} | {name}"] = {"panoramas_per_s": float(np.mean(rates)),
                                                "min_panoramas_per_s": float(np.min(rates)),
                                                "spread_mean_ms": float(np.mean(spreads)),
                                                "spread_max_ms": float(np.max(spreads))}
    return rows, figures


def selection_sets(raw: list) -> list:
    """[(profile, detector, attention, bag, graph)] from the --selection arguments, checked."""
    sets = []
    for profile, *paths in raw:
        if profile not in ("cpu", "paper"):
            raise ConfigError("--selection PROFILE", profile, "cpu or paper")
        if profile in (s[0] for s in sets):
            raise ConfigError("--selection PROFILE", profile, "each profile once")
        for what, path in zip(("DETECTOR", "ATTENTION", "BAG", "GRAPH"), paths):
            if not Path(path).exists():
                raise ConfigError(f"--selection {profile} {what}", path, "an existing file or bag directory")
        sets.append((profile, *(Path(x) for x in paths)))
    return sets


def run(args) -> int:
    sets = selection_sets(args.selection)
    out = results_dir("bench_perception", args.results)
    ceiling = matmul_ceiling_gflops(args.threads)
    rows, figures = [], {"matmul_ceiling_gflops": ceiling, "threads": args.threads}
    for profile in ("cpu", "paper"):
        for name, shape, med, p95, flops in latency(profile, args.threads, args.repeats, out):
            gf = flops / 1e9 if flops else None
            achieved = (flops / (med * 1e-3) / 1e9) if flops else None
            rows.append([profile, name, shape, med, p95, PAPER_MS[name], f"{med / PAPER_MS[name]:.2f}x",
                         f"{gf:.2f}" if gf else "-", f"{achieved:.1f}" if achieved else "-",
                         f"{ceiling / achieved:.1f}x" if achieved else "-"])
            figures[f"{profile}_{name}"] = {"median_ms": med, "p95_ms": p95, "gflop": gf, "achieved_gflops": achieved}
    sections = [("Latency per module (onnxruntime / OpenCV, this CPU)",
                 ["profile", "module", "input", "median ms", "p95 ms", "paper Jetson ms", "vs Jetson", "GFLOP",
                  "achieved GFLOP/s", "ceiling / achieved"], rows)]
    sync_rows, figures["frame_sync"] = frame_sync_rows(args.sync_runs)
    sections.append((f"Stitcher frame sync: four free-running 30-Hz cameras, simulated arrivals ({args.sync_runs} "
                     "runs of 10 s per row, wait_s 0.05 s, max_frame_age_s 0.2 s)",
                     ["arrivals", "rule", "panoramas / s", "min / s", "frames apart, mean ms", "max ms"], sync_rows))
    sel_rows, model_rows = [], []
    for profile, detector, attention, bag, graph in sets:
        sel = selection(detector, attention, bag, graph)
        figures.setdefault("selection", {})[profile] = sel
        sel_rows += [[profile, k, v["precision"], v["recall"], v["tp"], v["fp"], v["fn"]] for k, v in sel.items()]
        model_rows += [[profile, kind, str(path), training_budget(path)]
                       for kind, path in (("detector", detector), ("attention", attention))]
        model_rows.append([profile, "held-out bag", str(bag), f"graph: {graph}"])
    if sets:
        sections.append(("Attention selection on a held-out bag (followers)",
                         ["profile", "against", "precision", "recall", "tp", "fp", "fn"], sel_rows))
        sections.append(("Models behind the selection rows", ["profile", "model", "file", "training budget"],
                         model_rows))
    notes = (f"Matmul ceiling (fp32, {args.threads} threads, 1024^3): {ceiling:.1f} GFLOP/s. Goals: each cpu-profile "
             "module within 2x of the paper's Jetson time; the paper profile within 1.5x of the FLOP ceiling.")
    write_results("bench_perception", "cbc bench perception", sections, figures, args.results, notes)
    return 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc bench perception", __doc__)
    p.set_defaults(func=run)
    p.add_argument("--threads", type=int, default=2, help="onnxruntime / torch threads")
    p.add_argument("--repeats", type=int, default=30, help="timed runs per module")
    p.add_argument("--sync-runs", type=int, default=20, help="simulated 10-s runs per frame-sync row")
    p.add_argument("--selection", nargs=5, action="append", default=[],
                   metavar=("PROFILE", "DETECTOR", "ATTENTION", "BAG", "GRAPH"),
                   help="selection rows for one profile (cpu | paper): its trained detector.onnx and "
                        "attention.onnx, a held-out expert bag recorded with its cameras (cbc sim record "
                        "--profile), that bag's graph (cbc gvae infer); repeat for the other profile")
    p.add_argument("--results", default=None, help="results root (default: $CBC_RESULTS or ./results)")
    return cli_util.run(p, argv)
