"""onnxruntime sessions for the exported detector and attention net (what the nodes run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbc_sim.errors import InputError


class OnnxModel:
    def __init__(self, path: Path | str, threads: int = 1, make_command: str = "") -> None:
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

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: np.ascontiguousarray(x, np.float32)})[0]
