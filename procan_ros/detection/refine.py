"""Second stage of CubeNet (model version 2): learned sub-pixel refinement of each box edge.

The one-stage head regresses the four edges from the cells near the box centre; an edge 20–70 px
away is only seen through the coarse stride-16/32 features, so its position is off by ≈ 1 input
px (≈ 2.7 px at 853 × 480). The refiner looks at each edge *where it is*: for every detected box
and each of its four edges it cuts a strip of the network-input image across that edge, in a
canonical orientation (the edge runs top to bottom, the outside of the box is on the left):

* ``STRIP_W`` = 16 columns at 1 input px spacing, centred on the coarse edge (± 8 px), sampled
  bilinearly at sub-pixel positions;
* ``STRIP_H`` = 16 rows covering the box's extent along the edge plus a margin (10 % + 2 px on
  each side), each row summarising up to 4 sub-rows by their mean, max and min (so a corner that
  makes the box's extreme point is not averaged away);
* 10 channels: mean/max/min of R, G, B in [0, 1], and "inside the image" (0 beyond the image
  border, so a box cut by the border can snap to it).

A small CNN (:class:`EdgeRefiner`, 8 k parameters) turns the strip into one logit per column;
the refined edge is the soft-argmax over the column centres (sub-pixel, within ± 7.5 px of the
coarse edge; a strip without a visible edge gives a flat softmax ≈ no correction). All four edges
of all boxes go through one batched forward pass (+ ≈ 1.8 ms per frame on one core, measured on
the shared 2-core machine).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn as nn

STRIP_W = 16
STRIP_H = 16
HALF = STRIP_W // 2
CHANNELS = 10


def _conv_bn(c_in, c_out, k=3, s=1):
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False), nn.BatchNorm2d(c_out),
                         nn.SiLU(inplace=True))


class EdgeRefiner(nn.Module):
    """(N, CHANNELS, STRIP_H, STRIP_W) strips → (N,) edge offsets in px along the strip's columns
    (negative = towards the outside of the box)."""

    def __init__(self, c: int = 16):
        super().__init__()
        self.body = nn.Sequential(_conv_bn(CHANNELS, 8), _conv_bn(8, c, 3, (2, 1)), _conv_bn(c, c),
                                  _conv_bn(c, c, 3, (2, 1)))
        self.col = nn.Sequential(nn.Conv1d(2 * c, c, 3, 1, 1), nn.SiLU(inplace=True), nn.Conv1d(c, 1, 1))
        self.register_buffer("positions", torch.arange(STRIP_W, dtype=torch.float32) + 0.5 - HALF,
                             persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # a few strips (inference): oneDNN's per-call set-up costs ~0.4 ms per conv at these tiny
        # sizes and the plain im2col path is several times faster; big training batches keep oneDNN
        small = x.shape[0] <= 64 and torch.backends.mkldnn.enabled
        if small:
            torch.backends.mkldnn.enabled = False
        try:
            f = self.body(x)
            f = torch.cat([f.amax(2), f.mean(2)], 1)             # collapse rows → (N, 2c, W)
            logit = self.col(f)[:, 0]
        finally:
            if small:
                torch.backends.mkldnn.enabled = True
        return (torch.softmax(logit, -1) * self.positions).sum(-1)


_COLS = np.arange(STRIP_W, dtype=np.float32) + 0.5 - HALF
MAX_SUB = 4


def extract_strips(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Strips (4·len(boxes), CHANNELS, STRIP_H, STRIP_W) float32 of an RGB uint8 image (H, W, 3),
    boxes (n, ≥4) in *edge* px of that image (x = 0 its left edge); order box 0 edges 0..3, box 1…

    Strip geometry (edge k: 0 left, 1 top, 2 right, 3 bottom): column c (centre c + 0.5 − HALF)
    lies at ``e + s · (c + 0.5 − HALF)`` on the edge's normal axis, e the coarse edge, s = +1 for
    the left/top and −1 for the right/bottom edge (the outside always on the left); the rows run
    along the edge (top/bottom edges are transposed).
    Channels: mean, max and min over each row's sub-rows of R, G, B in [0, 1], and the share of
    the row inside the image. The four strips of a box use the same number of sub-rows,
    ``ceil(longest extent / STRIP_H)`` capped at ``MAX_SUB`` (sub-rows ≤ 3 px apart for the
    largest boxes of 320 × 192 input)."""
    h, w = image.shape[:2]
    out = np.empty((4 * len(boxes), CHANNELS, STRIP_H, STRIP_W), np.float32)
    for i, b in enumerate(boxes):
        x0, y0, x1, y1 = (float(v) for v in b[:4])
        bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        mw, mh = 0.1 * bw + 2.0, 0.1 * bh + 2.0
        sub = max(1, min(MAX_SUB, int(math.ceil(max(bw + 2 * mw, bh + 2 * mh) / STRIP_H))))
        n_rows = STRIP_H * sub
        u = (np.arange(n_rows, dtype=np.float32) + 0.5) / np.float32(n_rows)        # (R,)
        rows_v = np.float32(y0 - mh) + u * np.float32(bh + 2 * mh)                  # along left/right edges
        rows_h = np.float32(x0 - mw) + u * np.float32(bw + 2 * mw)                  # along top/bottom edges
        mx = np.empty((4, n_rows, STRIP_W), np.float32)
        my = np.empty((4, n_rows, STRIP_W), np.float32)
        mx[0] = x0 + _COLS[None, :]
        my[0] = rows_v[:, None]
        mx[2] = x1 - _COLS[None, :]
        my[2] = rows_v[:, None]
        my[1] = y0 + _COLS[None, :]
        mx[1] = rows_h[:, None]
        my[3] = y1 - _COLS[None, :]
        mx[3] = rows_h[:, None]
        # edge coordinates → pixel-centre coordinates (−0.5) for cv2.remap
        strip = cv2.remap(image, (mx - 0.5).reshape(4 * n_rows, STRIP_W), (my - 0.5).reshape(4 * n_rows, STRIP_W),
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        blk = strip.reshape(4, STRIP_H, sub, STRIP_W, 3)
        o = out[4 * i:4 * i + 4]
        o[:, 0:3] = blk.mean(2, dtype=np.float32).transpose(0, 3, 1, 2) * np.float32(1 / 255)
        o[:, 3:6] = blk.max(2).transpose(0, 3, 1, 2) * np.float32(1 / 255)
        o[:, 6:9] = blk.min(2).transpose(0, 3, 1, 2) * np.float32(1 / 255)
        inside = (np.clip(mx + 0.5, 0, 1) * np.clip(w + 0.5 - mx, 0, 1) * np.clip(my + 0.5, 0, 1)
                  * np.clip(h + 0.5 - my, 0, 1))
        o[:, 9] = inside.reshape(4, STRIP_H, sub, STRIP_W).mean(2)
    return out


def apply_offsets(boxes: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Boxes (n, ≥4) with each edge moved by its offset (n·4,) along the strip's columns."""
    out = np.array(boxes, np.float32, copy=True)
    d = np.asarray(offsets, np.float32).reshape(-1, 4)
    out[:, 0] += d[:, 0]
    out[:, 1] += d[:, 1]
    out[:, 2] -= d[:, 2]
    out[:, 3] -= d[:, 3]
    # never turn a box inside out
    cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    out[:, 0] = np.minimum(out[:, 0], cx - 0.5)
    out[:, 2] = np.maximum(out[:, 2], cx + 0.5)
    out[:, 1] = np.minimum(out[:, 1], cy - 0.5)
    out[:, 3] = np.maximum(out[:, 3], cy + 0.5)
    return out


def target_offsets(coarse: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Training targets (n·4,): the offsets that move the coarse edges onto the true ones."""
    d = np.stack([gt[:, 0] - coarse[:, 0], gt[:, 1] - coarse[:, 1],
                  coarse[:, 2] - gt[:, 2], coarse[:, 3] - gt[:, 3]], 1)
    return d.reshape(-1).astype(np.float32)


def refine_boxes(refiner: nn.Module, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Refined copies of ``boxes`` (n, ≥4 in edge px of ``image``; other columns kept)."""
    if len(boxes) == 0:
        return boxes
    strips = torch.from_numpy(extract_strips(image, boxes))
    with torch.inference_mode():
        off = refiner(strips).numpy()
    out = np.array(boxes, np.float32, copy=True)
    out[:, :4] = apply_offsets(boxes[:, :4], off)
    return out
