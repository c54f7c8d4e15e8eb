"""A classical OpenCV CubeSat detector, the benchmark's baseline (no learning).

Idea: the CubeSat is a compact, strongly edged, convex blob (bright rails around dark solar
cells) on a mostly dark or smooth background. On a half-resolution grey image (max of R, G, B,
Gaussian-smoothed): Canny edges → dilate/close → external contours; a contour is a candidate when
its box is at least 10 px a side and it is convex enough (solidity ≥ 0.55). The static capture-cage
rods are masked out: they are the robot's own fixed parts in the eye-in-hand image, so a rod mask
is a fair prior for a classical method (built once from a robot-only render, see
:func:`cage_mask`). Score = solidity × edge density of the box, in [0, 1]; the best-scoring
candidates are returned (NMS as for the network). Boxes in pixels of the input image.
"""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

from procan_ros.detection.model import nms

_CAGE = {}


def cage_mask(width: int = 853, height: int = 480) -> np.ndarray:
    """Boolean (H, W) mask of the pixels the capture cage covers (rendered once, no CubeSat)."""
    key = (width, height)
    if key not in _CAGE:
        import pybullet
        from procan_ros.detection.scene import DetectorScene

        scene = DetectorScene(width, height)
        try:
            scene.hide_cube()
            _, _, _, _, seg = pybullet.getCameraImage(width, height, scene.view, scene.proj,
                                                      renderer=pybullet.ER_TINY_RENDERER,
                                                      physicsClientId=scene.client)
            m = (np.asarray(seg).reshape(height, width) >= 0).astype(np.uint8)
            _CAGE[key] = cv2.dilate(m, np.ones((7, 7), np.uint8)) > 0
        finally:
            scene.close()
    return _CAGE[key]


class ContourDetector:
    def __init__(self, scale: float = 0.5, max_detections: int = 5, mask_cage: bool = True,
                 full_size=(853, 480)):
        self.scale = float(scale)
        self.max_detections = int(max_detections)
        self.mask = None
        if mask_cage:
            w, h = int(round(full_size[0] * scale)), int(round(full_size[1] * scale))
            self.mask = cv2.resize(cage_mask(*full_size).astype(np.uint8), (w, h),
                                   interpolation=cv2.INTER_NEAREST) > 0

    def detect(self, image: np.ndarray, score_threshold: float = 0.0) -> np.ndarray:
        """(k, 5) float32 [u_min, v_min, u_max, v_max, score] in pixels of ``image``."""
        h0, w0 = image.shape[:2]
        w, h = int(round(w0 * self.scale)), int(round(h0 * self.scale))
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        grey = cv2.GaussianBlur(small.max(axis=2), (5, 5), 1.2)
        edges = cv2.Canny(grey, 40, 110)
        if self.mask is not None and self.mask.shape == edges.shape:
            edges[self.mask] = 0
        closed = cv2.morphologyEx(cv2.dilate(edges, np.ones((3, 3), np.uint8)), cv2.MORPH_CLOSE,
                                  np.ones((7, 7), np.uint8))
        contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cands = []
        for c in contours:
            x, y, bw, bh = cv2.boundingRect(c)
            if bw < 10 or bh < 10 or bw > 0.98 * w and bh > 0.98 * h:
                continue
            area = cv2.contourArea(c)
            hull = cv2.contourArea(cv2.convexHull(c))
            solidity = area / hull if hull > 0 else 0.0
            if solidity < 0.55:
                continue
            density = float(np.count_nonzero(edges[y:y + bh, x:x + bw])) / (bw * bh)
            aspect = min(bw, bh) / max(bw, bh)
            score = solidity * min(1.0, 4 * density) * (0.5 + 0.5 * aspect)
            cands.append([x, y, x + bw, y + bh, score])
        if not cands:
            return np.zeros((0, 5), np.float32)
        d = np.array(cands, np.float64)
        d = d[nms(d[:, :4], d[:, 4], 0.3)][:self.max_detections]
        d = d[d[:, 4] >= score_threshold]
        # small-image edge px -> full-image centre-convention px
        d[:, [0, 2]] = d[:, [0, 2]] / self.scale - 0.5
        d[:, [1, 3]] = d[:, [1, 3]] / self.scale - 0.5
        return d.astype(np.float32)


def best_or_none(det: np.ndarray) -> Optional[np.ndarray]:
    return det[0] if len(det) else None
