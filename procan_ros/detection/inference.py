"""``Detector``: camera image → CubeSat boxes (ROS-free; the ``detector`` node wraps it).

Pre-processing: the RGB uint8 image (H, W, 3) is resized to the network input (``input_size``
[w, h] px, a multiple of 32; the default is the size the weights were trained at, 320 × 192 for
853 × 480 frames: no letterbox, the two axes are scaled independently) with ``cv2.INTER_AREA``
(the same resize as the training data), scaled to [0, 1]. Boxes come back in pixels of the
*input image* (u right, v down, top-left pixel centre (0, 0)): ``u = x_net · W / w − 0.5``.

Model version 2: after decoding, the edge refiner (:mod:`procan_ros.detection.refine`) moves each
box edge to sub-pixel precision from strips of the network-input image (``refine_edges``).
"""
from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np
import torch

from procan_ros.detection.model import decode, fuse_bn
from procan_ros.detection.refine import refine_boxes
from procan_ros.detection.weights import load_weights


class Detector:
    def __init__(self, weights: Optional[str] = None, score_threshold: float = 0.3, nms_iou: float = 0.5,
                 input_size: Optional[Sequence[int]] = None, threads: int = 1, max_detections: int = 10,
                 tta_views: int = 1, refine_edges: bool = True):
        """Raises WeightsError (missing/corrupt weights) or ValueError (bad settings).

        ``tta_views``: 1 = the image only; 2 = also its left-right mirror; 4 = also the up-down
        and both mirrors. The network's maps of the views are un-mirrored and averaged before
        decoding (one batched forward pass; finer boxes for ~1.7× / ~3× the inference time).
        ``refine_edges``: run the second stage (the edge refiner); False = one-stage boxes only."""
        model, self.meta = load_weights(weights)
        size = list(input_size) if input_size else self.meta["input_size"]
        if len(size) != 2 or any(int(s) != s or s < 32 or int(s) % 32 for s in size):
            raise ValueError(f"input_size must be [width, height], multiples of 32 px, got {list(size)}")
        if not 0 < score_threshold <= 1:
            raise ValueError(f"score_threshold must be in (0, 1], got {score_threshold}")
        if not 0 < nms_iou <= 1:
            raise ValueError(f"nms_iou must be in (0, 1], got {nms_iou}")
        if int(threads) < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.input_size = (int(size[0]), int(size[1]))
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        self.threads = int(threads)
        if int(tta_views) not in (1, 2, 4):
            raise ValueError(f"tta_views must be 1, 2 or 4, got {tta_views}")
        self.tta_views = int(tta_views)
        self.refine_edges = bool(refine_edges)
        torch.set_num_threads(self.threads)
        self.model = fuse_bn(model)

    def resize(self, image: np.ndarray) -> np.ndarray:
        """The RGB uint8 image at the network input size."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}")
        w, h = self.input_size
        interp = cv2.INTER_AREA if image.shape[1] > w else cv2.INTER_LINEAR
        return image if image.shape[:2] == (h, w) else cv2.resize(image, (w, h), interpolation=interp)

    @staticmethod
    def to_tensor(small: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(small.transpose(2, 0, 1))).float().div_(255.0)[None]

    def preprocess(self, image: np.ndarray) -> torch.Tensor:
        return self.to_tensor(self.resize(image))

    def detect(self, image: np.ndarray, score_threshold: Optional[float] = None) -> np.ndarray:
        """(k, 5) float32 [u_min, v_min, u_max, v_max, score] in pixels of ``image``, best first."""
        small = self.resize(image)
        x = self.to_tensor(small)
        with torch.inference_mode():
            if self.tta_views == 1:
                out = self.model(x)
            else:
                views = [x, x.flip(-1)] + ([x.flip(-2), x.flip(-2, -1)] if self.tta_views == 4 else [])
                o = self.model(torch.cat(views))
                maps = [o[0:1], o[1:2].flip(-1)[:, [0, 3, 2, 1, 4]]]          # un-mirror, swap l/r
                if self.tta_views == 4:
                    maps.append(o[2:3].flip(-2)[:, [0, 1, 4, 3, 2]])           # swap t/b
                    maps.append(o[3:4].flip(-2, -1)[:, [0, 3, 4, 1, 2]])
                out = torch.stack(maps).mean(0)
        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        det = decode(out, thr, self.nms_iou, self.max_detections)[0]
        if self.refine_edges and len(det):
            det = refine_boxes(self.model.refiner, small, det)
        sx = image.shape[1] / self.input_size[0]
        sy = image.shape[0] / self.input_size[1]
        det[:, [0, 2]] = det[:, [0, 2]] * sx - 0.5
        det[:, [1, 3]] = det[:, [1, 3]] * sy - 0.5
        return det
