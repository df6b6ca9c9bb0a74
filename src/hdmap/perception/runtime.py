"""onnxruntime sessions: CPU by default, threads pinned, clear errors for broken models.

The thread pool does not spin (``allow_spinning`` 0): a spinning pool keeps its threads busy
between and after runs, which doubles the CPU seconds an inference costs (hdmap-det-s at
640x384, 2 threads: 42-54 ms of CPU a frame spinning, 20-30 ms not) and, on a worker that
shares its cores with other processes, slows everything down. Outputs are the same."""

from __future__ import annotations

from pathlib import Path

import onnxruntime as ort

from hdmap.perception.manifest import ModelError

CPU = "CPUExecutionProvider"


def available_providers(wanted: str | tuple[str, ...] | None) -> tuple[str, ...]:
    """The execution providers to use, in order: those of ``wanted`` (a comma-separated
    string, ``HDMAP_ONNX_PROVIDERS``, or a tuple) that this onnxruntime build has, the CPU
    always last. A GPU worker with ``onnxruntime-gpu`` gets CUDA first; elsewhere CPU."""
    names = wanted.split(",") if isinstance(wanted, str) else list(wanted or ())
    have = set(ort.get_available_providers())
    chosen = [n.strip() for n in names if n.strip() in have and n.strip() != CPU]
    return (*dict.fromkeys(chosen), CPU)


def open_session(path: Path, threads: int = 2,
                 providers: tuple[str, ...] | None = None,
                 spin: bool = False) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "1" if spin else "0")
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(str(path), sess_options=opts,
                                    providers=list(providers or (CPU,)))
    except Exception as exc:  # onnxruntime raises its own untyped errors for bad graphs
        raise ModelError("model.unreadable", f"onnxruntime cannot load {path.name}: {exc}",
                         str(path), "export the model again (ONNX opset 12 or newer)") from exc
