"""CubeSat detector benchmark: CPU latency per 853 × 480 frame and accuracy, CubeNet (the shipped
weights, deployed input size) side by side with the classical OpenCV baseline, on the same images.

    .venv/bin/python benchmarks/detector_benchmark.py [--n 200] [--split test] [--weights PATH]

Images: the first N samples of a split rendered on the fly (default ``test``, seed 2, the
evaluation's test set). Latency = the whole per-frame work a node does after conversion: resize to
the input size, inference, decoding + NMS (network); resize, edges, contours (baseline); median
and 95th percentile over the N frames after 10 warm-up frames, with 1 and 2 threads
(``torch.set_num_threads`` / ``cv2.setNumThreads``). Accuracy: mAP@0.5, mAP@0.5:0.95, recall at the
operating threshold and box-centre errors (px) from :mod:`procan_ros.detection.evaluate`.
``--views`` times CubeNet with 1, 2 or 4 averaged mirrored views (the node's ``tta_views``); the
row "1 view, stage 1" is the network without its edge refiner (what model version 1 ran).
The machine's other load is not controlled: run it on an idle machine for clean figures.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from procan_ros.detection.baseline_opencv import ContourDetector  # noqa: E402
from procan_ros.detection.evaluate import load_eval_set, metrics  # noqa: E402
from procan_ros.detection.inference import Detector  # noqa: E402


def timed(fn, images, warmup=10):
    for img in images[:warmup]:
        fn(img)
    ts, outs = [], []
    for img in images:
        t0 = time.perf_counter()
        outs.append(fn(img))
        ts.append((time.perf_counter() - t0) * 1e3)
    return np.array(ts), outs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--split", default="test", choices=["test", "shifted"])
    ap.add_argument("--weights", default=None)
    ap.add_argument("--views", type=int, nargs="+", default=[1, 2], help="CubeNet tta_views to time")
    ap.add_argument("--no-one-stage", action="store_true",
                    help="leave out the row without the edge refiner (stage 1 only, 1 view)")
    ap.add_argument("--baseline-threshold", type=float, default=0.2, help="operating threshold of the baseline")
    args = ap.parse_args(argv)
    t0 = time.time()
    images, gts, _ = load_eval_set(args.split, args.n)
    print(f"{len(images)} {args.split} images {images.shape[2]}x{images.shape[1]} rendered in {time.time() - t0:.0f} s")
    nets = {f"CubeNet {v} view{'s' if v > 1 else ''}": Detector(args.weights, threads=1, tta_views=v)
            for v in args.views}
    net = next(iter(nets.values()))
    if not args.no_one_stage:
        nets["CubeNet 1 view, stage 1"] = Detector(args.weights, threads=1, refine_edges=False)
    base = ContourDetector()
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
        for name, d in nets.items():
            ts, det = timed(lambda im: d.detect(im, score_threshold=0.05), images)
            rows.append((name, threads, ts, det, d.score_threshold))
        ts, det = timed(lambda im: base.detect(im), images)
        rows.append(("OpenCV contours", threads, ts, det, args.baseline_threshold))
    print(f"\nCubeNet input {net.input_size[0]}x{net.input_size[1]} (weights {net.meta['path']}), "
          f"operating threshold {net.score_threshold}; baseline threshold {args.baseline_threshold}")
    print(f"{'method':<26}{'threads':>8}{'median ms':>11}{'p95 ms':>9}   accuracy")
    for name, threads, ts, det, thr in rows:
        m = metrics(det, gts, thr)
        print(f"{name:<26}{threads:>8}{np.median(ts):>11.2f}{np.percentile(ts, 95):>9.2f}   "
              f"mAP@0.5 {m['map50']:.3f}  mAP@0.5:0.95 {m['map50_95']:.3f}  recall {m['recall']:.3f}  "
              f"FP/img {m['fp_per_image']:.2f}  centre err med/p95 {m['centre_err_median_px']:.2f}/"
              f"{m['centre_err_p95_px']:.2f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
