"""Detection metrics and the evaluation command (``procan eval-detector``).

* AP at an IoU threshold: all detections (score ≥ 0.05) of all images ranked by score, greedy
  matching to unmatched ground truth at IoU ≥ t, area under the precision envelope (COCO-style
  101-point interpolation). mAP@0.5:0.95 = mean AP over t = 0.50, 0.55, …, 0.95 (one class).
* Recall at the operating threshold: share of ground-truth boxes matched (IoU ≥ 0.5) by a
  detection with score ≥ the operating threshold; false positives per image at that threshold.
* Box errors, on those matches, in pixels of the 853 × 480 camera image: centre error
  ‖c_pred − c_gt‖, size error (|Δw| + |Δh|) / 2; median and 95th percentile.
"""
from __future__ import annotations

import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from procan_ros.detection.model import box_iou_np

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.951, 0.05), 2)


def average_precision(dets: Sequence[np.ndarray], gts: Sequence[np.ndarray], iou_t: float) -> float:
    """AP of detections ``dets`` (per image (k, 5) x0 y0 x1 y1 score) against ``gts`` (per image
    (m, 4)); nan when there is no ground truth."""
    n_gt = sum(len(g) for g in gts)
    if n_gt == 0:
        return float("nan")
    records = []
    for i, d in enumerate(dets):
        for j in range(len(d)):
            records.append((float(d[j, 4]), i, j))
    records.sort(key=lambda r: -r[0])
    used = [np.zeros(len(g), bool) for g in gts]
    tp = np.zeros(len(records))
    for r, (_, i, j) in enumerate(records):
        g = gts[i]
        if len(g) == 0:
            continue
        ious = box_iou_np(dets[i][j:j + 1, :4].astype(np.float64), np.asarray(g, np.float64))[0]
        ious[used[i]] = -1
        k = int(np.argmax(ious))
        if ious[k] >= iou_t:
            used[i][k] = True
            tp[r] = 1
    if not records:
        return 0.0
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(records) + 1)
    env = np.maximum.accumulate(precision[::-1])[::-1]
    ap = 0.0
    for t in np.linspace(0, 1, 101):
        k = np.searchsorted(recall, t, side="left")
        ap += env[k] if k < len(env) else 0.0
    return float(ap / 101)


def match(dets: Sequence[np.ndarray], gts: Sequence[np.ndarray], score_threshold: float,
          iou_t: float = 0.5) -> Dict[str, np.ndarray]:
    """Greedy matching at an operating threshold: centre/size errors of the matches (px of the
    boxes given), true/false positive counts."""
    ce, se, tp, fp, n_gt = [], [], 0, 0, 0
    for d, g in zip(dets, gts):
        d = d[d[:, 4] >= score_threshold] if len(d) else d
        n_gt += len(g)
        used = np.zeros(len(g), bool)
        for j in range(len(d)):
            if len(g) == 0:
                fp += 1
                continue
            ious = box_iou_np(d[j:j + 1, :4].astype(np.float64), np.asarray(g, np.float64))[0]
            ious[used] = -1
            k = int(np.argmax(ious))
            if ious[k] >= iou_t:
                used[k] = True
                tp += 1
                b, t = d[j, :4], g[k]
                ce.append(np.hypot((b[0] + b[2] - t[0] - t[2]) / 2, (b[1] + b[3] - t[1] - t[3]) / 2))
                se.append((abs((b[2] - b[0]) - (t[2] - t[0])) + abs((b[3] - b[1]) - (t[3] - t[1]))) / 2)
            else:
                fp += 1
    return {"centre_err": np.array(ce), "size_err": np.array(se), "tp": tp, "fp": fp, "n_gt": n_gt}


def metrics(dets: Sequence[np.ndarray], gts: Sequence[np.ndarray], score_threshold: float) -> dict:
    """The figures the issue asks for (boxes in 853 × 480 camera px)."""
    aps = [average_precision(dets, gts, t) for t in IOU_THRESHOLDS]
    m = match(dets, gts, score_threshold)
    q = lambda a, p: float(np.percentile(a, p)) if len(a) else float("nan")  # noqa: E731
    return {"images": len(gts), "objects": int(m["n_gt"]), "map50": aps[0], "map50_95": float(np.mean(aps)),
            "recall": m["tp"] / max(1, m["n_gt"]), "fp_per_image": m["fp"] / max(1, len(gts)),
            "centre_err_median_px": q(m["centre_err"], 50), "centre_err_p95_px": q(m["centre_err"], 95),
            "size_err_median_px": q(m["size_err"], 50), "size_err_p95_px": q(m["size_err"], 95),
            "score_threshold": score_threshold}


def load_eval_set(split: str, n: int, seed: Optional[int] = None, data_dir: Optional[str] = None):
    """(images, gt boxes in 853 × 480 px): from a YOLO directory (boxes rescaled from its stored
    size to 853 × 480) or rendered on the fly at full resolution."""
    from procan_ros.detection import dataset as ds

    if data_dir:
        images, boxes, meta = ds.load_set(data_dir, n)
        h, w = images.shape[1:3]
        fw, fh = meta.get("render_size", [853, 480])
        scaled = []
        for b in boxes:
            b = (b + 0.5) * np.array([fw / w, fh / h, fw / w, fh / h]) - 0.5
            scaled.append(b)
        return images, scaled, (fw, fh)
    seed = ds.DEFAULT_SEEDS[split] if seed is None else seed
    images, boxes = [], []
    for img, box, _ in ds.iterate(split, seed, n):
        images.append(img)
        boxes.append(np.zeros((0, 4)) if box is None else np.asarray(box)[None])
    return np.stack(images), boxes, (images[0].shape[1], images[0].shape[0])


def run_detector(detector, images, full_size) -> List[np.ndarray]:
    """Detections (score ≥ 0.05) in full-resolution px for each image (a stored image at the input
    size is fed as is; its boxes are mapped to ``full_size``)."""
    out = []
    fw, fh = full_size
    for img in images:
        det = detector.detect(img, score_threshold=0.05)
        h, w = img.shape[:2]
        if (w, h) != (fw, fh):
            det[:, :4] = (det[:, :4] + 0.5) * np.array([fw / w, fh / h, fw / w, fh / h]) - 0.5
        out.append(det)
    return out


def format_metrics(name: str, m: dict) -> str:
    return (f"{name:<10} images {m['images']:>5}  objects {m['objects']:>5}  mAP@0.5 {m['map50']:.3f}  "
            f"mAP@0.5:0.95 {m['map50_95']:.3f}  recall@{m['score_threshold']:.2f} {m['recall']:.3f}  "
            f"FP/img {m['fp_per_image']:.3f}  centre err med/p95 {m['centre_err_median_px']:.2f}/"
            f"{m['centre_err_p95_px']:.2f} px  size err med/p95 {m['size_err_median_px']:.2f}/"
            f"{m['size_err_p95_px']:.2f} px")


def evaluate(weights: Optional[str], splits=("test", "shifted"), n: int = 500, data_root: Optional[str] = None,
             score_threshold: Optional[float] = None, threads: int = 2, tta_views: int = 1,
             log=print) -> dict:
    """Evaluate weights on the test and shifted sets; prints one line per set."""
    from pathlib import Path

    from procan_ros.detection.inference import Detector

    det = Detector(weights, threads=threads, tta_views=tta_views)
    thr = det.score_threshold if score_threshold is None else score_threshold
    results = {}
    for split in splits:
        t0 = time.time()
        data_dir = None
        if data_root and (Path(data_root) / split / "meta.json").is_file():
            data_dir = str(Path(data_root) / split)
        images, gts, full = load_eval_set(split, n, data_dir=data_dir)
        dets = run_detector(det, images, full)
        results[split] = metrics(dets, gts, thr)
        results[split]["source"] = data_dir or "rendered on the fly"
        log(format_metrics(split, results[split]) + f"   ({time.time() - t0:.0f} s, {results[split]['source']})")
    return results
