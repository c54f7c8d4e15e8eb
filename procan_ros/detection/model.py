"""``CubeNet``: a small YOLO-style one-stage, anchor-free detector (torch), its targets, loss and
decoding.

Architecture (input 3 × H × W RGB in [0, 1], default 320 × 192): a conv backbone down to stride 32
(3×3 stride-2 convs, depthwise-separable residual blocks, BN + SiLU), a top-down FPN-lite path back
to stride 8, and one head on the stride-8 grid (40 × 24 cells at 320 × 192) predicting per cell

* an objectness/centre logit (CenterNet-style Gaussian heat-map target, focal loss), and
* the box as distances (l, t, r, b) from the cell centre to the box edges, ``stride · exp(raw)``
  (FCOS-style; GIoU + L1 loss on the cells near the centre).

Second stage (model version 2): :class:`~procan_ros.detection.refine.EdgeRefiner` (``refiner``)
moves each decoded box edge to sub-pixel precision from a strip of the input image across it;
:class:`~procan_ros.detection.inference.Detector` runs it after :func:`decode`.

Decoding: sigmoid scores, 3 × 3 max-pool peak picking, score threshold, box voting (the boxes of
the peak's 3 × 3 neighbours averaged, weighted by score — sub-pixel precision), then NMS by IoU.
Coordinates out of :func:`decode` are *input-image edge coordinates* in px: x = 0 is the left
edge of the network input, x = W its right edge (see :mod:`procan_ros.detection.inference` for
the mapping to camera pixels).
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from procan_ros.detection.refine import EdgeRefiner

MODEL_NAME = "cubenet"
MODEL_VERSION = 2        # 2: + the edge refiner (``refiner.*``, :mod:`.refine`); 1 = one stage only
STRIDE = 8


def conv_bn(c_in, c_out, k=3, s=1, groups=1):
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, s, k // 2, groups=groups, bias=False),
                         nn.BatchNorm2d(c_out), nn.SiLU(inplace=True))


class DWBlock(nn.Module):
    """Residual depthwise-separable block: dw 3×3 → pw 1×1."""

    def __init__(self, c):
        super().__init__()
        self.dw = conv_bn(c, c, 3, 1, groups=c)
        self.pw = conv_bn(c, c, 1)

    def forward(self, x):
        return x + self.pw(self.dw(x))


def down(c_in, c_out):
    """Stride-2 depthwise 3×3 then pointwise 1×1 (a cheap downsampling conv)."""
    return nn.Sequential(conv_bn(c_in, c_in, 3, 2, groups=c_in), conv_bn(c_in, c_out, 1))


class CubeNet(nn.Module):
    def __init__(self, width: Sequence[int] = (16, 32, 64, 96, 128)):
        super().__init__()
        c1, c2, c3, c4, c5 = width
        self.width = list(width)
        self.stem = conv_bn(3, c1, 3, 2)                                   # /2
        self.s2 = nn.Sequential(down(c1, c2), DWBlock(c2))                 # /4
        self.s3 = nn.Sequential(down(c2, c3), DWBlock(c3), DWBlock(c3))    # /8
        self.s4 = nn.Sequential(down(c3, c4), DWBlock(c4), DWBlock(c4))    # /16
        self.s5 = nn.Sequential(down(c4, c5), DWBlock(c5), DWBlock(c5))    # /32
        self.lat5 = conv_bn(c5, c4, 1)
        self.td4 = DWBlock(c4)
        self.lat4 = conv_bn(c4, c3, 1)
        self.td3 = nn.Sequential(DWBlock(c3), DWBlock(c3))
        self.head = nn.Sequential(DWBlock(c3), nn.Conv2d(c3, 5, 1))
        with torch.no_grad():
            self.head[-1].bias.zero_()
            self.head[-1].bias[0] = -4.6      # prior score 0.01
            self.head[-1].bias[1:] = 1.0      # ~ 2.7 cells to each edge
        # second stage (model version 2), created last so that the one-stage layers draw the
        # same initial weights as version 1 for a given seed; not part of forward()
        self.refiner = EdgeRefiner()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, 3, H, W) RGB in [0, 1] → (N, 5, H/8, W/8): [score logit, l, t, r, b raw]."""
        x = self.s2(self.stem(x))
        p3 = self.s3(x)
        p4 = self.s4(p3)
        p5 = self.s5(p4)
        t4 = self.td4(p4 + F.interpolate(self.lat5(p5), size=p4.shape[-2:], mode="nearest"))
        t3 = self.td3(p3 + F.interpolate(self.lat4(t4), size=p3.shape[-2:], mode="nearest"))
        return self.head(t3)


def cell_centres(h: int, w: int, device=None):
    ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * STRIDE
    xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * STRIDE
    return torch.meshgrid(ys, xs, indexing="ij")


def raw_to_boxes(out: torch.Tensor) -> torch.Tensor:
    """(N, 5, h, w) → (N, 4, h, w) boxes x0, y0, x1, y1 (input edge px)."""
    n, _, h, w = out.shape
    cy, cx = cell_centres(h, w, out.device)
    d = STRIDE * torch.exp(out[:, 1:5].clamp(-6, 6))
    return torch.stack([cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3]], dim=1)


# ----------------------------------------------------------------------------- training targets

def make_targets(boxes: List[np.ndarray], h: int, w: int):
    """Per image boxes (k, 4) in input edge px → heat (N, 1, h, w), box targets (N, 4, h, w),
    box weights (N, 1, h, w)."""
    n = len(boxes)
    heat = np.zeros((n, 1, h, w), np.float32)
    tbox = np.zeros((n, 4, h, w), np.float32)
    wbox = np.zeros((n, 1, h, w), np.float32)
    ys = (np.arange(h) + 0.5)[:, None]
    xs = (np.arange(w) + 0.5)[None, :]
    for i, bs in enumerate(boxes):
        for b in bs:
            bw, bh = (b[2] - b[0]) / STRIDE, (b[3] - b[1]) / STRIDE
            cx, cy = (b[0] + b[2]) / 2 / STRIDE, (b[1] + b[3]) / 2 / STRIDE
            sigma = float(np.clip(0.15 * np.sqrt(bw * bh), 0.6, 3.0))
            g = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma ** 2)).astype(np.float32)
            jc, ic = min(w - 1, max(0, int(cx))), min(h - 1, max(0, int(cy)))
            g[ic, jc] = 1.0
            heat[i, 0] = np.maximum(heat[i, 0], g)
            sel = (g > 0.5) & (g >= wbox[i, 0])
            tbox[i][:, sel] = np.asarray(b, np.float32)[:, None]
            wbox[i, 0][sel] = g[sel]
    return torch.from_numpy(heat), torch.from_numpy(tbox), torch.from_numpy(wbox)


def giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of boxes (..., 4) x0 y0 x1 y1."""
    ix0, iy0 = torch.max(a[..., 0], b[..., 0]), torch.max(a[..., 1], b[..., 1])
    ix1, iy1 = torch.min(a[..., 2], b[..., 2]), torch.min(a[..., 3], b[..., 3])
    inter = (ix1 - ix0).clamp(min=0) * (iy1 - iy0).clamp(min=0)
    area_a = (a[..., 2] - a[..., 0]).clamp(min=0) * (a[..., 3] - a[..., 1]).clamp(min=0)
    area_b = (b[..., 2] - b[..., 0]).clamp(min=0) * (b[..., 3] - b[..., 1]).clamp(min=0)
    union = area_a + area_b - inter + 1e-6
    ex0, ey0 = torch.min(a[..., 0], b[..., 0]), torch.min(a[..., 1], b[..., 1])
    ex1, ey1 = torch.max(a[..., 2], b[..., 2]), torch.max(a[..., 3], b[..., 3])
    enclose = (ex1 - ex0) * (ey1 - ey0) + 1e-6
    iou = inter / union
    return iou - (enclose - union) / enclose


def loss_fn(out: torch.Tensor, heat: torch.Tensor, tbox: torch.Tensor, wbox: torch.Tensor):
    """(total, dict of parts): CenterNet focal loss on the score map + GIoU and L1 (stride units)
    on the boxes of the cells near each centre."""
    logit = out[:, :1]
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0
    n_pos = pos.sum().clamp(min=1).float()
    pos_loss = -(torch.log(p) * (1 - p) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - heat) ** 4)[~pos].sum()
    l_heat = (pos_loss + neg_loss) / n_pos
    pred = raw_to_boxes(out)
    wsum = wbox.sum().clamp(min=1e-6)
    if wbox.sum() > 0:
        pm = pred.permute(0, 2, 3, 1)
        tm = tbox.permute(0, 2, 3, 1)
        wm = wbox[:, 0]
        l_giou = ((1 - giou(pm, tm)) * wm).sum() / wsum
        l_l1 = ((pm - tm).abs().sum(-1) * wm).sum() / wsum / STRIDE
    else:
        l_giou = out.sum() * 0
        l_l1 = out.sum() * 0
    total = l_heat + 2.0 * l_giou + 1.0 * l_l1
    return total, {"heat": float(l_heat.detach()), "giou": float(l_giou.detach()), "l1": float(l_l1.detach())}


# ----------------------------------------------------------------------------- decoding

def box_iou_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of boxes a (n, 4) and b (m, 4)."""
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ab = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(aa[:, None] + ab[None, :] - inter, 1e-9)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression, highest score first."""
    order = np.argsort(-scores)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        ious = box_iou_np(boxes[i:i + 1], boxes[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.array(keep, int)


def decode(out: torch.Tensor, score_threshold: float = 0.3, nms_iou: float = 0.5, max_det: int = 10):
    """Network output (N, 5, h, w) → per image an (k, 5) array [x0, y0, x1, y1, score] in input
    edge px, sorted by score."""
    scores = torch.sigmoid(out[:, 0])
    boxes = raw_to_boxes(out)
    peak = F.max_pool2d(scores[:, None], 3, 1, 1)[:, 0]
    n, h, w = scores.shape
    # box voting over each peak's 3x3 neighbourhood, score-weighted
    wts = F.pad(scores[:, None], (1, 1, 1, 1))
    bx = F.pad(boxes, (1, 1, 1, 1))
    num = torch.zeros_like(boxes)
    den = torch.zeros_like(scores)[:, None]
    for dy in range(3):
        for dx in range(3):
            ws = wts[:, :, dy:dy + h, dx:dx + w]
            num += ws * bx[:, :, dy:dy + h, dx:dx + w]
            den += ws
    voted = num / den.clamp(min=1e-9)
    results = []
    for i in range(n):
        s = scores[i]
        mask = (s >= peak[i]) & (s >= score_threshold)
        idx = torch.nonzero(mask.flatten()).flatten()
        if idx.numel() == 0:
            results.append(np.zeros((0, 5), np.float32))
            continue
        sc = s.flatten()[idx]
        order = torch.argsort(sc, descending=True)[:max_det * 3]
        idx, sc = idx[order], sc[order]
        b = voted[i].reshape(4, -1)[:, idx].T
        dets = np.concatenate([b.detach().cpu().numpy(), sc.detach().cpu().numpy()[:, None]], 1)
        keep = nms(dets[:, :4], dets[:, 4], nms_iou)[:max_det]
        results.append(dets[keep].astype(np.float32))
    return results


def fuse_bn(model: nn.Module) -> nn.Module:
    """Fold every Conv2d → BatchNorm2d pair into the conv (inference only; in place)."""
    for mod in model.modules():
        if isinstance(mod, nn.Sequential) and len(mod) >= 2 and isinstance(mod[0], nn.Conv2d) \
                and isinstance(mod[1], nn.BatchNorm2d):
            conv, bn = mod[0], mod[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            with torch.no_grad():
                conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
                bias = bn.bias - bn.running_mean * scale
                if conv.bias is not None:
                    bias = bias + conv.bias * scale
                conv.bias = nn.Parameter(bias)
            mod[1] = nn.Identity()
    return model


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
