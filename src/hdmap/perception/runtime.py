"""onnxruntime sessions: CPU by default, threads pinned, clear errors for broken models."""

from __future__ import annotations

from pathlib import Path

import onnxruntime as ort

from hdmap.perception.manifest import ModelError


def open_session(path: Path, threads: int = 2,
                 providers: tuple[str, ...] = ("CPUExecutionProvider",)) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=list(providers))
    except Exception as exc:  # onnxruntime raises its own untyped errors for bad graphs
        raise ModelError("model.unreadable", f"onnxruntime cannot load {path.name}: {exc}",
                         str(path), "export the model again (ONNX opset 12 or newer)") from exc
