"""The reference networks, small enough for a phone-class CPU budget.

* :class:`YoloS` -- a YOLOv5-style detector: CSP (C3) backbone, SPPF, PAN neck, and a YOLO
  head at strides 8, 16, 32, anchor-free (one box per cell), exported with its decode so the
  ONNX output is YOLOv5's classic layout ``[B, N, 5 + nc]`` (cx, cy, w, h in input pixels,
  objectness, class scores).
* :class:`CrfDepth` -- a NeW-CRFs-style depth network: a convolutional encoder (strides 4 to
  32) and a decoder whose blocks are neural window fully-connected CRFs (multi-head attention
  inside windows, queries from the decoder, keys and values from the encoder skip) at three
  scales; output metres, ``max_depth`` x sigmoid.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F  # noqa: N812


def conv(c1: int, c2: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c1, c2, k, s, k // 2, bias=False), nn.BatchNorm2d(c2),
                         nn.SiLU(inplace=True))


class Bottleneck(nn.Module):
    def __init__(self, c: int, shortcut: bool = True) -> None:
        super().__init__()
        self.cv1, self.cv2, self.add = conv(c, c, 1), conv(c, c, 3), shortcut

    def forward(self, x: Tensor) -> Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """CSP bottleneck with three convolutions (YOLOv5)."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = True) -> None:
        super().__init__()
        h = c2 // 2
        self.cv1, self.cv2, self.cv3 = conv(c1, h, 1), conv(c1, h, 1), conv(2 * h, c2, 1)
        self.m = nn.Sequential(*(Bottleneck(h, shortcut) for _ in range(n)))

    def forward(self, x: Tensor) -> Tensor:
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], 1))


class SPPF(nn.Module):
    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        h = c1 // 2
        self.cv1, self.cv2 = conv(c1, h, 1), conv(4 * h, c2, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x: Tensor) -> Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat([x, y1, y2, self.m(y2)], 1))


class YoloS(nn.Module):
    strides = (8, 16, 32)

    def __init__(self, nc: int, w: tuple[int, int, int, int, int] = (16, 32, 64, 96, 128)):
        super().__init__()
        self.nc = nc
        self.export_decode = False
        self.stem = nn.Sequential(conv(3, w[0], 3, 2), conv(w[0], w[1], 3, 2), C3(w[1], w[1]))
        self.d3 = nn.Sequential(conv(w[1], w[2], 3, 2), C3(w[2], w[2], 2))
        self.d4 = nn.Sequential(conv(w[2], w[3], 3, 2), C3(w[3], w[3], 2))
        self.d5 = nn.Sequential(conv(w[3], w[4], 3, 2), C3(w[4], w[4]), SPPF(w[4], w[4]))
        self.lat5, self.top4 = conv(w[4], w[3], 1), C3(2 * w[3], w[3], shortcut=False)
        self.lat4, self.top3 = conv(w[3], w[2], 1), C3(2 * w[2], w[2], shortcut=False)
        self.down3, self.bot4 = conv(w[2], w[2], 3, 2), C3(w[2] + w[2], w[3], shortcut=False)
        self.down4, self.bot5 = conv(w[3], w[3], 3, 2), C3(w[3] + w[3], w[4], shortcut=False)
        self.heads = nn.ModuleList(nn.Conv2d(c, 5 + nc, 1) for c in (w[2], w[3], w[4]))
        for h, s in zip(self.heads, self.strides, strict=True):
            b = h.bias.data  # type: ignore[union-attr]
            b[4] = -4.5 - 0.0 * s  # objectness prior: few cells hold objects
            b[5:] = -3.0

    def forward(self, x: Tensor) -> list[Tensor] | Tensor:
        p3 = self.d3(self.stem(x))
        p4 = self.d4(p3)
        p5 = self.d5(p4)
        l5 = self.lat5(p5)
        t4 = self.top4(torch.cat([F.interpolate(l5, scale_factor=2.0), p4], 1))
        l4 = self.lat4(t4)
        o3 = self.top3(torch.cat([F.interpolate(l4, scale_factor=2.0), p3], 1))
        o4 = self.bot4(torch.cat([self.down3(o3), l4], 1))
        o5 = self.bot5(torch.cat([self.down4(o4), l5], 1))
        outs = [h(o) for h, o in zip(self.heads, (o3, o4, o5), strict=True)]
        return self.decode(outs) if self.export_decode else outs

    def decode(self, outs: list[Tensor]) -> Tensor:
        """Raw head maps -> [B, N, 5 + nc]: cx, cy, w, h (input px), sigmoid obj and classes."""
        res = []
        for o, s in zip(outs, self.strides, strict=True):
            b, c, h, w = o.shape
            o = o.permute(0, 2, 3, 1).reshape(b, h * w, c)
            gy, gx = torch.meshgrid(torch.arange(h, dtype=o.dtype),
                                    torch.arange(w, dtype=o.dtype), indexing="ij")
            grid = torch.stack([gx, gy], -1).reshape(1, h * w, 2)
            xy = (o[..., :2].sigmoid() * 2.0 - 0.5 + grid) * s
            wh = torch.exp(o[..., 2:4].clamp(-6.0, 6.0)) * s
            res.append(torch.cat([xy, wh, o[..., 4:].sigmoid()], -1))
        return torch.cat(res, 1)


class WindowCrf(nn.Module):
    """A neural window fully-connected CRF block: inside non-overlapping windows, every pixel
    of the decoder state attends to every pixel of the encoder skip (multi-head), and the
    message updates the state (NeW CRFs, Yuan et al. 2022, simplified)."""

    def __init__(self, c_state: int, c_skip: int, c: int, heads: int = 4, window: int = 6):
        super().__init__()
        self.win, self.heads = window, heads
        self.q = nn.Conv2d(c_state, c, 1)
        self.kv = nn.Conv2d(c_skip, 2 * c, 1)
        self.proj = nn.Conv2d(c, c, 1)
        self.inp = nn.Conv2d(c_state, c, 1)
        self.ffn = nn.Sequential(conv(c, c, 3), nn.Conv2d(c, c, 1))

    def forward(self, state: Tensor, skip: Tensor) -> Tensor:
        b, _, h, w = state.shape
        s = self.win
        ph, pw = (s - h % s) % s, (s - w % s) % s
        q, kv = self.q(state), self.kv(skip)
        if ph or pw:
            q, kv = F.pad(q, (0, pw, 0, ph)), F.pad(kv, (0, pw, 0, ph))
        c = q.shape[1]
        hh, ww = q.shape[2] // s, q.shape[3] // s
        d = c // self.heads

        def windows(t: Tensor, ch: int) -> Tensor:
            t = t.reshape(b, ch, hh, s, ww, s).permute(0, 2, 4, 3, 5, 1)
            return t.reshape(b * hh * ww, s * s, ch)

        qw = windows(q, c).reshape(-1, s * s, self.heads, d).transpose(1, 2)
        k, v = windows(kv, 2 * c).chunk(2, -1)
        k = k.reshape(-1, s * s, self.heads, d).transpose(1, 2)
        v = v.reshape(-1, s * s, self.heads, d).transpose(1, 2)
        att = torch.softmax(qw @ k.transpose(-1, -2) / d**0.5, -1) @ v  # (bw, heads, s*s, d)
        att = att.transpose(1, 2).reshape(b, hh, ww, s, s, c).permute(0, 5, 1, 3, 2, 4)
        att = att.reshape(b, c, hh * s, ww * s)[:, :, :h, :w]
        x = self.inp(state) + self.proj(att)
        return x + self.ffn(x)


class CrfDepth(nn.Module):
    def __init__(self, max_depth: float = 80.0, w: tuple[int, int, int, int] = (32, 48, 96, 128)):
        super().__init__()
        self.max_depth = max_depth
        self.e1 = nn.Sequential(conv(3, w[0], 3, 2), conv(w[0], w[0], 3, 2))  # /4
        self.e2 = nn.Sequential(conv(w[0], w[1], 3, 2), C3(w[1], w[1]))  # /8
        self.e3 = nn.Sequential(conv(w[1], w[2], 3, 2), C3(w[2], w[2]))  # /16
        self.e4 = nn.Sequential(conv(w[2], w[3], 3, 2), C3(w[3], w[3]), SPPF(w[3], w[3]))  # /32
        self.crf3 = WindowCrf(w[3], w[2], w[2])
        self.crf2 = WindowCrf(w[2], w[1], w[1])
        self.crf1 = WindowCrf(w[1], w[0], w[0])
        self.out = nn.Sequential(conv(w[0], 16, 3), nn.Conv2d(16, 1, 3, padding=1))

    def forward(self, x: Tensor) -> Tensor:
        f1 = self.e1(x)
        f2 = self.e2(f1)
        f3 = self.e3(f2)
        f4 = self.e4(f3)
        s = self.crf3(F.interpolate(f4, size=f3.shape[2:], mode="bilinear"), f3)
        s = self.crf2(F.interpolate(s, size=f2.shape[2:], mode="bilinear"), f2)
        s = self.crf1(F.interpolate(s, size=f1.shape[2:], mode="bilinear"), f1)
        d = self.out(s)
        d = F.interpolate(d, size=x.shape[2:], mode="bilinear")
        return self.max_depth * torch.sigmoid(d)  # [B, 1, H, W] metres
