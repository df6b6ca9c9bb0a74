"""Rebuild a :class:`training.nets.YoloS` checkpoint from an exported detector ONNX file.

``torch.onnx.export`` in eval mode folds each batch norm into the convolution before it, so
the ONNX file holds, per ``conv()`` block, one weight and one bias. Loading them back gives a
network that computes the same function in eval mode: the convolution takes the folded
weight, its batch norm becomes the identity plus the folded bias (weight 1, running mean 0,
running variance ``1 - eps``). The convolutions are matched by execution order (the ONNX
graph's Conv nodes are in the order the traced forward ran them) and checked by shape;
:func:`max_difference` compares the rebuilt network with onnxruntime on an input.

Fine-tuning such a network must keep the batch norms in eval mode (their statistics are
the identity now): ``train_detector.py --init-onnx`` does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from training.nets import YoloS


def _convs_in_call_order(model: nn.Module, x: torch.Tensor) -> list[nn.Conv2d]:
    order: list[nn.Conv2d] = []
    hooks = [m.register_forward_hook(lambda mod, _i, _o: order.append(mod))  # type: ignore[arg-type]
             for m in model.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    return order


def rebuild(onnx_path: Path, nc: int, size_wh: tuple[int, int]) -> YoloS:
    """A YoloS (eval mode) whose forward equals the ONNX model's raw head maps."""
    g = onnx.load(str(onnx_path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    convs = [n for n in g.node if n.op_type == "Conv"]
    model = YoloS(nc).eval()
    order = _convs_in_call_order(model, torch.zeros(1, 3, size_wh[1], size_wh[0]))
    if len(order) != len(convs):
        raise ValueError(f"{len(convs)} Conv nodes in {onnx_path}, {len(order)} in YoloS")
    bn_after = {}
    for mod in model.modules():  # conv() blocks: Sequential(Conv2d, BatchNorm2d, SiLU)
        if isinstance(mod, nn.Sequential) and len(mod) == 3 and isinstance(mod[0], nn.Conv2d) \
                and isinstance(mod[1], nn.BatchNorm2d):
            bn_after[id(mod[0])] = mod[1]
    with torch.no_grad():
        for conv, node in zip(order, convs, strict=True):
            w = inits[node.input[1]]
            b = inits[node.input[2]] if len(node.input) > 2 else np.zeros(w.shape[0], np.float32)
            if tuple(w.shape) != tuple(conv.weight.shape):
                raise ValueError(f"shape {w.shape} in ONNX node {node.name}, "
                                 f"{tuple(conv.weight.shape)} in YoloS")
            conv.weight.copy_(torch.from_numpy(w.copy()))
            bn = bn_after.get(id(conv))
            if bn is None:  # a head: a plain conv with its own bias
                assert conv.bias is not None
                conv.bias.copy_(torch.from_numpy(b.copy()))
            else:
                bn.weight.fill_(1.0)
                bn.bias.copy_(torch.from_numpy(b.copy()))
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
    return model


def max_difference(model: YoloS, onnx_path: Path, x: np.ndarray) -> float:
    """Largest absolute difference between the rebuilt model's decoded output and
    onnxruntime's on ``x`` (1, 3, H, W) float32."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    ref = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    model.eval()
    model.export_decode = True
    try:
        with torch.no_grad():
            got = model(torch.from_numpy(x)).numpy()  # type: ignore[union-attr]
    finally:
        model.export_decode = False
    return float(np.abs(got - ref).max())
