"""The committed default models (models/*_cpu.*) and the record of how they were made.

`models/MANIFEST.json` holds, for each model: its file hash, the exact commands that made
it (seed included), the hashes of their input files, the quality it reached, and a *tiny*
recipe: the same commands on tiny inputs with the quality they gave when the manifest was
written.  `cbc models check` reruns every tiny recipe and fails when a command no longer
runs, makes a model of another shape, or lands outside the recorded quality band
(tests/test_default_models.py).  `cbc models manifest` rewrites the manifest from the run
folders under results/ (it needs those inputs; a fresh clone only checks); `cbc models
manifest NAME ...` rewrites only those models' entries.

Commands are strings with `{tmp}` standing for a scratch folder; they are run through the
`cbc` dispatcher from the repository root.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cbc_sim import cli_util
from cbc_sim.errors import ConfigError, InputError

from .pipeline import REPO

MANIFEST = REPO / "models" / "MANIFEST.json"


@dataclass
class Metric:
    """Where a run writes its quality figure: kind json | history (best epoch) | npz_meta, a file, a key."""
    kind: str
    path: str
    key: str
    higher_is_better: bool
    tolerance: float            # allowed |reproduced - recorded| for the tiny recipe
    relative: bool = False      # tolerance as a fraction of the recorded value

    def allowed(self, recorded: float) -> float:
        return self.tolerance * abs(recorded) if self.relative else self.tolerance

    def read(self, tmp: Path) -> float:
        path = Path(self.path.format(tmp=tmp))
        if not path.exists():
            raise InputError(path, None, "missing: the recipe's commands should have written it")
        if self.kind == "json":
            return float(json.loads(path.read_text())[self.key])
        if self.kind == "history":       # the epoch kept as best.pt (lowest validation loss)
            history = json.loads(path.read_text())
            return float(min(history, key=lambda h: h["val_loss"])[self.key])
        if self.kind == "npz_meta":
            return float(json.loads(str(np.load(path)["meta"]))[self.key])
        raise ValueError(f"unknown metric kind {self.kind!r}")


@dataclass
class Recipe:
    model: str                      # file under models/
    commands: list[str]             # as they were run (paths relative to the repository)
    artifact: str                   # the file the last command wrote, copied to models/
    seed: int
    inputs: list[str]               # files or folders hashed as the commands' inputs
    quality: Metric                 # the full run's figure, read from its run folder ({tmp} unused)
    tiny_commands: list[str]
    tiny_artifact: str
    tiny_metric: Metric
    note: str = ""
    reconstructed: bool = False     # True: the run predates command recording; commands rebuilt from its files
    extra: dict = field(default_factory=dict)


RECIPES = [
    Recipe(
        model="detector_cpu.onnx",
        commands=["cbc detector train --out results/models/detector_cpu_v5 --scenes 4000 --epochs 15",
                  "cbc detector calibrate --model results/models/detector_cpu_v5/detector.onnx"],
        artifact="results/models/detector_cpu_v5/detector.onnx", seed=0, inputs=[],
        quality=Metric("json", "results/models/detector_cpu_v5/eval.json", "map50", True, 0.0),
        tiny_commands=["cbc detector train --out {tmp}/detector --scenes 400 --epochs 4 --eval-scenes 40 "
                       "--calibration-scenes 40 --seed 0 --quiet"],
        tiny_artifact="{tmp}/detector/detector.onnx",
        tiny_metric=Metric("json", "{tmp}/detector/eval.json", "map50", True, 0.1),
        note="scenes are rendered from the seed (no input files), 30% of them with a robot 0.32-0.7 m away; "
             "mAP@0.5 on 300 held-out scenes, seed 999; output stride 2; 1877 s of training on 2026-12-16, "
             "sharing the 2 cores with lighter jobs. v5 is v4's recipe after two fixes: the mirror augmentation's "
             "centre offset (v4 put its boxes 1.0 px left of their labels, mAP 0.927) and the renderer's "
             "half-pixel drawing offset; the train command ends with a width calibration on 300 scenes, the "
             "second command refits it on the same scenes. Recalibrated on 2026-12-21 with that second command, "
             "which since then also fits the box height offset (height_offset_px 1.14) for ranging partly hidden "
             "robots; the weights and mAP are unchanged. Recalibrated again later that day with the same command, "
             "which since then also fits the height's weight in a whole box's field angle (height_weight 0.476: "
             "rms field-angle error 5.21 mrad by width, 5.41 by height, 4.07 by the mean, 1086 boxes) and leaves "
             "boxes whose height the cameras' view cuts out of the offset fit (1.14 -> 1.19 px); knots, weights "
             "and mAP unchanged"),
    Recipe(
        model="attention_cpu.onnx",
        commands=["cbc sim record --scenario two_groups --duration 90 --frame-rate 5 --seed 11 "
                  "--out results/pipeline/expert_bag --quiet",
                  "cbc labels --bag results/pipeline/expert_bag --out results/pipeline/labels --quiet",
                  "cbc attention train --labels results/pipeline/labels --use truth --epochs 30 --seed 1 "
                  "--out results/models/attention_truth_cpu_s1 --quiet"],
        artifact="results/models/attention_truth_cpu_s1/attention.onnx", seed=1,
        inputs=["results/pipeline/labels/labels.npz"],
        quality=Metric("json", "results/models/attention_truth_cpu_s1/train.json", "val_kl", False, 0.0),
        tiny_commands=["cbc labels --bag bags/sample_two_groups --out {tmp}/labels --quiet",
                       "cbc attention train --labels {tmp}/labels --use truth --epochs 5 --seed 0 "
                       "--out {tmp}/attention --quiet"],
        tiny_artifact="{tmp}/attention/attention.onnx",
        tiny_metric=Metric("json", "{tmp}/attention/train.json", "val_kl", False, 0.1),
        note="imitates the TRUE-graph labels, not the GVAE's (cbc labels without --graph). Chosen on 2026-12-17 "
             "among three nets by the lowest closed-loop AE on perception episodes of their own (cbc policy eval "
             "--mode perception --episodes 10 --duration 20 --seed 200, the truth policy of that day's demo): "
             "the previous committed net (2026-12-13 labels, drawn before the renderer's half-pixel fix) 0.068, "
             "this recipe with --seed 0 0.057, with --seed 1 (this net) 0.056; the table's episodes (seeds "
             "100-109) were not used for the choice. 30 epochs took 845 s on 2 shared cores"),
    Recipe(
        model="gvae_cpu.pt",
        commands=["cbc sim dataset --out results/data/flocking_2k --sims 2000 --steps 50 --seed 0 --workers 2 --quiet",
                  "cbc bench graph --data results/data/flocking_2k --seeds 3 --reuse"],
        artifact="results/bench_graph/runs/gvae_seed0/best.pt", seed=0,
        inputs=["results/data/flocking_2k/train.npz", "results/data/flocking_2k/val.npz"],
        quality=Metric("history", "results/bench_graph/runs/gvae_seed0/history.json", "val_f1", True, 0.0),
        tiny_commands=["cbc sim dataset --out {tmp}/flocking --sims 100 --steps 50 --seed 0 --workers 1 --quiet",
                       "cbc gvae train --data {tmp}/flocking --preset cpu --epochs 6 --seed 0 --threads 1 "
                       "--out {tmp}/gvae"],
        tiny_artifact="{tmp}/gvae/best.pt",
        # reconstruction loss: on tiny data the edge F1 stays at 0 and would check nothing
        tiny_metric=Metric("history", "{tmp}/gvae/history.json", "val_loss", False, 0.1, relative=True),
        reconstructed=True,
        note="the seed-0 run of cbc bench graph. It was made by `cbc gvae train --preset cpu --seed 0` "
             "(the bench's config, CPU training is deterministic: its first 8 epochs matched the bench's own "
             "run digit for digit) and placed in the bench's run folder for `--reuse` (with a done.json). The "
             "dataset was written with expert.yaw_gain 2.0, before the default became 0 (headings only: "
             "positions and velocities, the GVAE's input, do not depend on it)"),
    Recipe(
        model="policy_cpu.npz",
        commands=["cbc sim dataset --scenario two_groups --sims 100 --steps 300 --stride 1 --seed 5 --push-std 0.3 "
                  "--out results/data/two_groups_policy_push --workers 2 --quiet",
                  "cbc policy train --data results/data/two_groups_policy_push --selection truth "
                  "--out models/policy_cpu.npz --epochs 60"],
        artifact="models/policy_cpu.npz", seed=0,
        inputs=["results/data/two_groups_policy_push/train.npz", "results/data/two_groups_policy_push/val.npz"],
        quality=Metric("npz_meta", "models/policy_cpu.npz", "val_action_error", False, 0.0),
        tiny_commands=["cbc sim dataset --scenario two_groups --sims 10 --steps 300 --stride 1 --seed 5 --push-std 0.3 "
                       "--out {tmp}/two_groups --workers 1 --quiet",
                       "cbc policy train --data {tmp}/two_groups --selection truth --out {tmp}/policy.npz --epochs 3"],
        tiny_artifact="{tmp}/policy.npz",
        tiny_metric=Metric("npz_meta", "{tmp}/policy.npz", "val_action_error", False, 0.01),
        note="trained on the true graph; `--selection gvae` is what `cbc demo` trains. The data pushes the "
             "followers off their motion (--push-std 0.3), as the demo's does, so that the clone has seen the expert "
             "back off from close neighbours. Its val_action_error is measured on the last 8 of the 80 training "
             "simulations, never trained on (2026-12-24; the model before it validated on a random tenth of the samples, "
             "0.0147). `cbc policy eval --policy truth=models/policy_cpu.npz --episodes 5 --duration 30` (oracle): "
             "AE 0.0354 +- 0.0081, TE 0.04 m, AMD 0.87 m, closest pair 0.69 m; the model before it (sample split): "
             "AE 0.0363 +- 0.0062, TE 0.03 m, AMD 0.87 m, closest pair 0.69 m"),
]


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def model_signature(path: Path) -> dict:
    """What must match between a committed model and its tiny reproduction: the model's shape."""
    path = Path(path)
    if path.suffix == ".onnx":
        import onnx
        m = onnx.load(str(path))
        dims = lambda vs: [[d.dim_value for d in v.type.tensor_type.shape.dim] for v in vs]
        return {"inputs": dims(m.graph.input), "outputs": dims(m.graph.output)}
    if path.suffix == ".npz":
        z = np.load(path)
        return {k: list(z[k].shape) for k in z.files if k != "meta"}
    if path.suffix == ".pt":
        import torch
        ck = torch.load(path, map_location="cpu", weights_only=False)
        return {"method": ck["method"], "parameters": {k: list(v.shape) for k, v in ck["state_dict"].items()}}
    raise ValueError(f"no signature for {path}")


# The tiny recipes are far from converged, so their quality follows every rounding: the detector's
# tiny mAP@0.5 was 0.556 with oneDNN's AVX2 convolutions and 0.722 with its AVX-512 ones (seed 0;
# seeds 1 and 2 gave 0.385 and 0.701 with AVX-512; 2026-12-20). oneDNN picks its kernels by the
# CPU, so the tiny runs (and the manifest's tiny values, made by the same function) cap it at AVX2:
# x86-64 machines with and without AVX-512 then agree.  A value set in the environment wins.
TINY_NUMERICS_ENV = {"ONEDNN_MAX_CPU_ISA": "AVX2"}


def run_commands(commands: list[str], tmp: Path, log: Path, env: dict | None = None) -> None:
    """Run each command (with {tmp} filled in) from the repository root, output into log;
    env: environment variables set for them where the environment has none."""
    child_env = {**(env or {}), **os.environ}
    with open(log, "a") as fh:
        for c in commands:
            line = c.format(tmp=tmp)
            fh.write(f"$ {line}\n")
            fh.flush()
            rc = subprocess.run(shlex.split(line), cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                                env=child_env).returncode
            if rc != 0:
                tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
                raise RuntimeError(f"`{line}` failed with exit {rc}:\n{tail}")


def run_tiny(recipe: Recipe, tmp: Path) -> tuple[float, dict, float]:
    """Run the tiny recipe in tmp: (quality, model signature, seconds)."""
    t0 = time.monotonic()
    run_commands(recipe.tiny_commands, tmp, tmp / "commands.log", TINY_NUMERICS_ENV)
    value = recipe.tiny_metric.read(tmp)
    return value, model_signature(Path(recipe.tiny_artifact.format(tmp=tmp))), time.monotonic() - t0


def manifest_entry(r: Recipe) -> dict:
    """The manifest entry of one recipe, from its run folder (its tiny recipe rerun)."""
    artifact, model = REPO / r.artifact, REPO / "models" / r.model
    missing = [p for p in [artifact, *(REPO / i for i in r.inputs)] if not p.exists()]
    if missing:
        raise InputError(missing[0], None, f"missing: an input of {r.model}; run its commands first: {r.commands}")
    if sha256(artifact) != sha256(model):
        raise InputError(model, None, f"differs from {r.artifact}; copy the artifact to models/ first")
    with tempfile.TemporaryDirectory(prefix=f"cbc_tiny_{Path(r.model).stem}_") as tmp:
        value, signature, secs = run_tiny(r, Path(tmp))
    if signature != model_signature(model):
        raise RuntimeError(f"the tiny recipe of {r.model} makes a model of another shape: {signature}")
    entry = {
        "sha256": sha256(model), "bytes": model.stat().st_size, "commands": r.commands, "seed": r.seed,
        "inputs": {i: sha256(REPO / i) for i in r.inputs}, "reconstructed_commands": r.reconstructed,
        "quality": {r.quality.key: r.quality.read(Path("."))}, "note": r.note,
        "tiny": {"commands": r.tiny_commands, "metric": r.tiny_metric.key, "value": value,
                 "tolerance": r.tiny_metric.allowed(value), "seconds": round(secs, 1)}}
    print(f"{r.model}: {r.quality.key} {entry['quality'][r.quality.key]:.4f}; tiny "
          f"{r.tiny_metric.key} {value:.4f} in {secs:.0f} s", flush=True)
    return entry


def write_manifest(out: Path = MANIFEST, only: list[str] | None = None) -> dict:
    """Rewrite the manifest from the run folders; with `only`, just those models' entries (the
    others are kept from the current manifest, so their run folders are not needed)."""
    names = [r.model for r in RECIPES]
    unknown = [n for n in only or [] if n not in names]
    if unknown:
        raise ConfigError("models", unknown[0], f"one of {', '.join(names)}")
    kept = load_manifest(out)["models"] if only else {}
    models = {r.model: manifest_entry(r) if not only or r.model in only else kept[r.model] for r in RECIPES}
    from cbc_sim.results import machine_info
    doc = {"format": "cbc-model-manifest", "version": 1, "machine": machine_info(), "models": models}
    if only:
        doc["machine"]["updated_models"] = list(only)
    tmp_out = out.with_suffix(".json.partial")
    tmp_out.write_text(json.dumps(doc, indent=1) + "\n")
    tmp_out.replace(out)
    return doc


def load_manifest(path: Path = MANIFEST) -> dict:
    if not path.exists():
        raise InputError(path, None, "missing: the model manifest (cbc models manifest writes it)")
    doc = json.loads(path.read_text())
    if doc.get("format") != "cbc-model-manifest":
        raise InputError(path, "format", f"expected 'cbc-model-manifest', got {doc.get('format')!r}")
    return doc


def check_model(name: str, manifest: dict, tmp: Path) -> dict:
    """Verify one committed model against the manifest and rerun its tiny recipe."""
    entry = manifest["models"][name]
    model = REPO / "models" / name
    if not model.exists():
        raise InputError(model, None, f"missing: a committed model listed in {MANIFEST.name}")
    if sha256(model) != entry["sha256"]:
        raise InputError(model, "sha256", f"expected {entry['sha256']} as recorded in {MANIFEST.name}; "
                         "the file changed without a new manifest (cbc models manifest)")
    recipe = next(r for r in RECIPES if r.model == name)
    if recipe.tiny_commands != entry["tiny"]["commands"]:
        raise InputError(MANIFEST, f"models.{name}.tiny.commands",
                         "expected the tiny commands of cbc_policy.default_models.RECIPES; rewrite the manifest")
    value, signature, secs = run_tiny(recipe, tmp)
    return {"model": name, "value": value, "recorded": entry["tiny"]["value"], "tolerance": entry["tiny"]["tolerance"],
            "same_shape": signature == model_signature(model), "seconds": secs,
            "ok": signature == model_signature(model) and abs(value - entry["tiny"]["value"]) <= entry["tiny"]["tolerance"]}


def cmd_manifest(args) -> int:
    write_manifest(only=args.models or None)
    print(f"wrote {MANIFEST}")
    return 0


def cmd_check(args) -> int:
    manifest = load_manifest()
    failed = 0
    for name in args.models or list(manifest["models"]):
        with tempfile.TemporaryDirectory(prefix="cbc_check_") as tmp:
            r = check_model(name, manifest, Path(tmp))
        failed += not r["ok"]
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {name}: tiny {r['value']:.4f} (recorded {r['recorded']:.4f} "
              f"+- {r['tolerance']}), same shape {r['same_shape']}, {r['seconds']:.0f} s", flush=True)
    return 1 if failed else 0


def main(argv=None) -> int:
    p = cli_util.parser("cbc models", __doc__)
    sub = cli_util.subparsers(p)
    m = cli_util.add_command(sub, "manifest", cmd_manifest, "rewrite models/MANIFEST.json from the run folders")
    m.add_argument("models", nargs="*", help="only these models' entries (default: all)")
    c = cli_util.add_command(sub, "check", cmd_check, "rerun every tiny recipe against the manifest")
    c.add_argument("models", nargs="*", help="model files to check (default: all)")
    return cli_util.run(p, argv)
