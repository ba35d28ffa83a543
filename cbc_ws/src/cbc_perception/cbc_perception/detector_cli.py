"""`cbc detector train|eval|export`: the robot detector, trained from scratch on rendered scenes.

  cbc detector train --out RUN [--profile cpu|paper] [--scenes 3000]   -> RUN/detector.pt, .onnx, eval.json
  cbc detector eval --model RUN/detector.onnx [--scenes 300 --seed 999]  (mAP@0.5 on held-out scenes)
  cbc detector export --run RUN                                          (ONNX opset 17, static shape)
  cbc detector calibrate --model RUN/detector.onnx [--scenes 300 --seed 998]  (box-width calibration)

Training ends with the width calibration (detector.fit_width_calibration) fitted on
held-out scenes of the simulator's nominal look, the one sim_node renders; it is stored
in the ONNX file's metadata ("width_calibration") and applied by OnnxDetector.detect.
The same scenes give the px by which boxes run taller than their robots' geometric height
(detector.fit_height_offset, metadata "height_offset_px"), which detector.HeightCue takes
out when it ranges a robot by its box height, and the weight of the height's field angle in
its mean with the width's for a whole box (detector.fit_height_weight, metadata "height_weight").
On real cameras, recalibrate on labelled frames of their look.

Held-out scenes use seeds the training never saw (different worlds, looks and poses).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from cbc_sim import cli_util
from cbc_sim.camera import load_rig
from cbc_sim.errors import InputError
from cbc_sim.params import SimParams

from .detector import (DetectorConfig, HeightCue, average_precision, build_net, calibrate_box_widths, decode,
                       detector_loss, encode_targets, fit_height_offset, fit_height_weight, fit_width_calibration,
                       matched_boxes, matched_widths)
from .scenes import random_scenes
from .stitch import seen_rows

TRAIN_SEED_BASE, EVAL_SEED, CALIBRATION_SEED = 1000, 999, 998


def to_input(panorama: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """[3, H, W] float32 input (0-255) at the detector's size."""
    img = panorama
    if img.shape[:2] != (config.input_height, config.input_width):
        img = cv2.resize(img, (config.input_width, config.input_height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img.transpose(2, 0, 1), np.float32)


def scale_boxes(boxes: np.ndarray, panorama_shape: tuple, config: DetectorConfig) -> np.ndarray:
    sx = config.input_width / panorama_shape[1]
    sy = config.input_height / panorama_shape[0]
    return boxes * np.array([sx, sy, sx, sy])


def make_set(rig, config: DetectorConfig, n: int, seed: int, progress: bool):
    from tqdm import tqdm
    xs, boxes = [], []
    for pano, b, _ in tqdm(random_scenes(rig, n, seed), total=n, desc="rendering scenes", disable=not progress,
                           dynamic_ncols=True):
        xs.append(to_input(pano, config).astype(np.uint8))
        boxes.append(scale_boxes(b, pano.shape, config))
    return np.stack(xs), boxes


def train(out: Path, profile: str, scenes: int, epochs: int | None, seed: int, progress: bool = True,
          eval_scenes: int = 300, calibration_scenes: int = 300) -> dict:
    import torch
    torch.set_num_threads(os.cpu_count() or 1)
    torch.manual_seed(seed)
    config = DetectorConfig.profile(profile)
    if epochs is not None:
        config.epochs = epochs
    config.seed = seed
    rig = load_rig(None, profile)
    out.mkdir(parents=True, exist_ok=True)
    x, boxes = make_set(rig, config, scenes, TRAIN_SEED_BASE + seed, progress)
    stride = config.output_stride
    targets = encode_targets(boxes, config.input_height // stride, config.input_width // stride, stride)
    net = build_net(config)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=1e-4)
    steps = config.epochs * ((len(x) + config.batch_size - 1) // config.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=steps)
    rng = np.random.default_rng(seed)
    t0 = time.monotonic()
    from tqdm import tqdm
    bar = tqdm(range(config.epochs), desc="detector epochs", disable=not progress, dynamic_ncols=True)
    for _ in bar:
        net.train()
        order = rng.permutation(len(x))
        for s in range(0, len(order), config.batch_size):
            b = order[s:s + config.batch_size]
            xb = torch.from_numpy(x[b].astype(np.float32))
            tb = torch.from_numpy(targets[b])
            if rng.random() < 0.5:      # mirror: robots look the same both ways
                xb, tb = xb.flip(-1), flip_targets(tb)
            loss, parts = detector_loss(net(xb), tb)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        bar.set_postfix(focal=f"{parts['focal']:.3f}", reg=f"{parts['reg']:.3f}")
    seconds = time.monotonic() - t0
    torch.save({"config": config.to_dict(), "state_dict": net.state_dict(), "profile": profile}, out / "detector.pt")
    onnx_path = export(out)
    calibration = calibrate(onnx_path, profile, calibration_scenes, CALIBRATION_SEED, progress)
    result = evaluate(onnx_path, profile, eval_scenes, EVAL_SEED, progress)
    result.update({"calibration": calibration, "train_scenes": scenes, "epochs": config.epochs,
                   "train_seconds": seconds, "profile": profile, "command": cli_util.command_line("cbc detector")})
    (out / "eval.json").write_text(json.dumps(result, indent=1))
    return result


def flip_targets(t):
    """The targets of the mirrored image (flip(-1) of an input w cells wide): a centre at cx
    cells (cell ix, offset dx = cx - ix) moves to w - cx, which is cell w - 1 - ix (where
    the flipped maps put it) at offset 1 - dx.  (Until this was fixed the offset was -dx,
    a cell too far left in every mirrored batch: the committed detector put its boxes
    1.0 px left of their labels, a bearing bias of 12 mrad in the cpu profile.)"""
    import torch
    t = t.flip(-1).clone()
    t[:, 3] = torch.where(t[:, 5] > 0, 1.0 - t[:, 3], t[:, 3])
    return t


def load_torch(run: Path):
    import torch
    path = run / "detector.pt" if run.is_dir() else run
    if not path.is_file():
        raise InputError(path, None, "detector checkpoint not found (cbc detector train)")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    config = DetectorConfig(**ck["config"])
    net = build_net(config)
    net.load_state_dict(ck["state_dict"])
    return net.eval(), config, ck.get("profile", "cpu")


def export(run: Path) -> Path:
    """RUN/detector.onnx (see onnx_runtime.export_onnx) with the config as metadata."""
    from .onnx_runtime import export_onnx
    net, config, profile = load_torch(run)
    path = (run if run.is_dir() else run.parent) / "detector.onnx"
    return export_onnx(net, (3, config.input_height, config.input_width), path, "raw",
                       {"cbc_model": "detector", "profile": profile, "config": json.dumps(config.to_dict())})


class OnnxDetector:
    """The detector as the node runs it: onnxruntime + numpy decoding."""

    def __init__(self, path: Path | str, threads: int = 1) -> None:
        from .onnx_runtime import OnnxModel
        self.model = OnnxModel(path, threads, "cbc detector train --out models/detector", kind="detector")
        self.config = DetectorConfig(**self.model.config)
        # [[panorama px, ratio], ...]; a model exported before calibration existed has none
        self.width_calibration = json.loads(self.model.meta.get("width_calibration", "[]"))
        # px the boxes run taller than the robots' geometric height (detector.HeightCue); 0 when
        # the model was calibrated before that was fitted
        self.height_offset_px = float(self.model.meta.get("height_offset_px", 0.0))
        # weight of a whole box's height in its field angle; 0 (widths only) when calibrated
        # before it was fitted
        self.height_weight = float(self.model.meta.get("height_weight", 0.0))

    def height_cue(self, rig, robot_height_m: float, diameter_m: float, **options) -> HeightCue:
        """The detector.HeightCue of this model's boxes on `rig` (options: HeightCue's other fields;
        height_weight=None: the model's)."""
        if options.get("height_weight") is None:
            options["height_weight"] = self.height_weight
        return HeightCue(robot_height_m, diameter_m, rig.camera_height_m, self.height_offset_px,
                         seen_rows_px=seen_rows(rig), **options)

    def detect(self, panorama: np.ndarray, calibrated: bool = True):
        """(boxes [K, 4] in panorama px, scores [K]) of one RGB panorama; box widths corrected by
        the model's width calibration unless `calibrated` is False."""
        x = to_input(panorama, self.config)[None]
        boxes, scores = decode(self.model(x), self.config.score_threshold, self.config.max_detections,
                               self.config.output_stride)[0]
        sx = panorama.shape[1] / self.config.input_width
        sy = panorama.shape[0] / self.config.input_height
        boxes = boxes * np.array([sx, sy, sx, sy])
        return (calibrate_box_widths(boxes, self.width_calibration) if calibrated else boxes), scores


def width_figures(pred_w_px: np.ndarray, true_w_px: np.ndarray) -> dict:
    """How far predicted box widths are from the true ones (matched boxes, IoU >= 0.5)."""
    ratio = np.asarray(pred_w_px) / np.maximum(np.asarray(true_w_px), 1e-9)
    if not ratio.size:
        return {"matched_boxes": 0, "width_ratio_median": float("nan"), "width_error_abs_median": float("nan")}
    return {"matched_boxes": int(ratio.size), "width_ratio_median": float(np.median(ratio)),
            "width_error_abs_median": float(np.median(np.abs(ratio - 1.0)))}


def calibrate(model_path: Path, profile: str, scenes: int, seed: int, progress: bool = True) -> dict:
    """Fit the width calibration on `scenes` nominal-look scenes (seed `seed`), store it in the
    model file's metadata and return the knots and the width figures before and after."""
    from tqdm import tqdm
    from .onnx_runtime import set_metadata
    det = OnnxDetector(model_path, threads=os.cpu_count() or 1)
    rig = load_rig(None, profile)
    raw, truths, physical = [], [], []
    for pano, boxes, whole_px in tqdm(random_scenes(rig, scenes, seed, randomize=False), total=scenes,
                                      desc="calibration scenes", disable=not progress, dynamic_ncols=True):
        raw.append(det.detect(pano, calibrated=False))
        truths.append(boxes)
        physical.append(whole_px)
    raw_widths = matched_widths(raw, truths, truth_widths=physical)
    knots = fit_width_calibration(*raw_widths)
    corrected = [(calibrate_box_widths(b, knots), s) for b, s in raw]
    robot = SimParams().robot
    whole_boxes = matched_boxes(corrected, truths, truth_widths=physical)
    cue = HeightCue(robot.height_m, robot.diameter_m, rig.camera_height_m, seen_rows_px=seen_rows(rig))
    cue.offset_px = fit_height_offset(*whole_boxes, rig.panorama, cue)
    cue.height_weight, field_angle = fit_height_weight(*whole_boxes, rig.panorama, cue)
    set_metadata(model_path, {"width_calibration": json.dumps(knots), "height_offset_px": repr(cue.offset_px),
                              "height_weight": repr(cue.height_weight)})
    return {"knots": knots, "height_offset_px": cue.offset_px, "height_weight": cue.height_weight,
            "field_angle": field_angle, "scenes": scenes, "seed": seed,
            "look": "nominal (randomize=False)",
            "target": "physical width of whole robots (scenes.whole_robot_widths_px)",
            "before": width_figures(*raw_widths),
            "after": width_figures(*matched_widths(corrected, truths, truth_widths=physical))}


def evaluate(model_path: Path, profile: str, scenes: int, seed: int, progress: bool = True) -> dict:
    """mAP@0.5 and width figures against the scenes' label boxes, of the raw boxes: the width
    calibration targets the robots' physical widths (for the PLKF), not the labels' pixel extents."""
    det = OnnxDetector(model_path, threads=os.cpu_count() or 1)
    rig = load_rig(None, profile)
    preds, truths = [], []
    for pano, boxes, _ in random_scenes(rig, scenes, seed):
        det.config.score_threshold, keep = 0.05, det.config.score_threshold
        b, s = det.detect(pano, calibrated=False)
        det.config.score_threshold = keep
        preds.append((b, s))
        truths.append(boxes)
    ap = average_precision(preds, truths, 0.5)
    operating = [(b[s >= det.config.score_threshold], s[s >= det.config.score_threshold]) for b, s in preds]
    return {"map50": ap, "eval_scenes": scenes, "eval_seed": seed, "boxes": int(sum(len(t) for t in truths)),
            "width": width_figures(*matched_widths(operating, truths))}


def cmd_train(args) -> int:
    r = train(Path(args.out), args.profile, args.scenes, args.epochs, args.seed, not args.quiet, args.eval_scenes,
              args.calibration_scenes)
    c = r["calibration"]
    print(f"detector -> {args.out}: mAP@0.5 {r['map50']:.3f} on {r['eval_scenes']} held-out scenes "
          f"({r['train_seconds']:.0f} s training); width calibration on {c['scenes']} nominal-look scenes: "
          f"predicted/physical width median {c['before']['width_ratio_median']:.3f} -> {c['after']['width_ratio_median']:.3f}")
    return 0


def cmd_eval(args) -> int:
    r = evaluate(Path(args.model), args.profile, args.scenes, args.seed, not args.quiet)
    print(json.dumps(r))
    return 0


def cmd_calibrate(args) -> int:
    r = calibrate(Path(args.model), args.profile, args.scenes, args.seed, not args.quiet)
    b, a, f = r["before"], r["after"], r["field_angle"]
    print(f"width calibration -> {args.model}: {len(r['knots'])} knots from {a['matched_boxes']} boxes; "
          f"predicted/physical width median {b['width_ratio_median']:.3f} -> {a['width_ratio_median']:.3f}, "
          f"|error| median {b['width_error_abs_median']:.3f} -> {a['width_error_abs_median']:.3f}; "
          f"box height offset {r['height_offset_px']:.2f} px; field angle of whole boxes as the mean of width and "
          f"height, the height weighted {r['height_weight']:.3f}: rms error {f['rms_by_width_mrad']:.2f} (width) / "
          f"{f['rms_by_height_mrad']:.2f} (height) -> {f['rms_by_mean_mrad']:.2f} mrad on {f['boxes']} boxes")
    return 0


def cmd_export(args) -> int:
    print(f"wrote {export(Path(args.run))}")
    return 0


def build_parser():
    p = cli_util.parser("cbc detector", __doc__)
    sub = cli_util.subparsers(p)
    t = cli_util.add_command(sub, "train", cmd_train, "train on rendered scenes, export ONNX, report mAP@0.5")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--profile", default="cpu", choices=["cpu", "paper"], help="camera/detector profile")
    t.add_argument("--scenes", type=int, default=3000, help="training scenes")
    t.add_argument("--epochs", type=int, default=None, help="override the profile's epochs")
    t.add_argument("--seed", type=int, default=0, help="seed (scenes and training)")
    t.add_argument("--eval-scenes", dest="eval_scenes", type=int, default=300, help="held-out scenes for mAP")
    t.add_argument("--calibration-scenes", dest="calibration_scenes", type=int, default=300,
                   help="nominal-look scenes for the box-width calibration (0 = none)")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    e = cli_util.add_command(sub, "eval", cmd_eval, "mAP@0.5 on held-out rendered scenes (onnxruntime)")
    e.add_argument("--model", required=True, help="detector.onnx")
    e.add_argument("--profile", default="cpu", choices=["cpu", "paper"], help="camera profile of the scenes")
    e.add_argument("--scenes", type=int, default=300, help="held-out scenes")
    e.add_argument("--seed", type=int, default=EVAL_SEED, help="scene seed (training uses 1000 + seed)")
    e.add_argument("--quiet", action="store_true", help="no progress bars")
    c = cli_util.add_command(sub, "calibrate", cmd_calibrate,
                             "fit the box-width calibration and height offset on nominal-look scenes and store them in the model")
    c.add_argument("--model", required=True, help="detector.onnx (rewritten in place, metadata only)")
    c.add_argument("--profile", default="cpu", choices=["cpu", "paper"], help="camera profile of the scenes")
    c.add_argument("--scenes", type=int, default=300, help="calibration scenes")
    c.add_argument("--seed", type=int, default=CALIBRATION_SEED, help="scene seed (eval uses 999, training 1000 + seed)")
    c.add_argument("--quiet", action="store_true", help="no progress bars")
    x = cli_util.add_command(sub, "export", cmd_export, "export RUN/detector.pt to RUN/detector.onnx")
    x.add_argument("--run", required=True, help="run directory")
    return p


def main(argv=None) -> int:
    return cli_util.run(build_parser(), argv)
