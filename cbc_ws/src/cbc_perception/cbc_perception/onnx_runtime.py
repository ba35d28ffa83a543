"""ONNX export of the detector and attention net, and the onnxruntime sessions the nodes run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cbc_sim.errors import InputError


def export_onnx(net, input_chw: tuple, path: Path, output_name: str, metadata: dict) -> Path:
    """One image in, one tensor out: opset 17, static shape [1, C, H, W], the legacy
    (TorchScript) exporter; metadata (str -> str, e.g. cbc_model, profile, config) is
    stored in the file, where OnnxModel reads it back."""
    import torch
    torch.onnx.export(net.eval(), torch.zeros(1, *input_chw), str(path), opset_version=17, dynamo=False,
                      input_names=["image"], output_names=[output_name])
    set_metadata(path, metadata)
    return path


def set_metadata(path: Path, updates: dict) -> None:
    """Add or replace metadata entries (str -> str) of an ONNX file; the file is replaced
    atomically, so an interrupted write leaves the old model whole."""
    import onnx
    path = Path(path)
    try:
        model = onnx.load(str(path))
    except Exception as exc:
        raise InputError(path, None, f"not a loadable ONNX model ({exc})") from None
    kept = [e for e in model.metadata_props if e.key not in updates]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    for key, value in updates.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    tmp = path.with_name(path.name + ".tmp")
    onnx.save(model, str(tmp))
    tmp.replace(path)


class OnnxModel:
    def __init__(self, path: Path | str, threads: int = 1, make_command: str = "", kind: str | None = None) -> None:
        """kind: the `cbc_model` metadata the file must carry ("detector", "attention"), if any."""
        import onnxruntime as ort
        path = Path(path)
        if not path.is_file():
            hint = f"; make it with `{make_command}`" if make_command else ""
            raise InputError(path, None, f"model file not found{hint}")
        opts = ort.SessionOptions()
        # onnxruntime ignores OMP_NUM_THREADS: set the pool size explicitly.
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise InputError(path, None, f"not a loadable ONNX model ({exc})") from None
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.input_shape = tuple(inp.shape)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.meta = dict(meta)
        if kind is not None and self.meta.get("cbc_model") != kind:
            raise InputError(path, "metadata", f"not a CBC {kind} model")

    @property
    def config(self) -> dict:
        """The training config stored at export."""
        return json.loads(self.meta["config"])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: np.ascontiguousarray(x, np.float32)})[0]
