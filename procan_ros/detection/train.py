"""Training of CubeNet from scratch on a generated YOLO set (``procan train-detector``).

Recipe (the shipped weights; see :data:`DEFAULTS`): the ``train`` split (seed 1, 8000 images),
stored at the input size 320 × 192; the last 300 images are held out for monitoring; 9 epochs,
AdamW (lr 3e-3, weight decay 5e-4), batch 32, cosine schedule with 5 % warm-up, random
horizontal/vertical flips (the cage and the cube are symmetric under both), ``torch`` seeded,
``torch.set_num_threads(1)`` (38 min on the shared 2-core machine; with 2 threads on
oversubscribed cores OpenMP ran 7× slower). A checkpoint is written after every epoch (so a run that is
stopped still leaves usable weights); the final weights carry the recipe and the validation
figures. Deterministic for a given seed, thread count and torch build (two short runs gave
bit-identical weights; the full 38-min run was not repeated).
"""
from __future__ import annotations

import json
import math
import time

import numpy as np
import torch

from procan_ros.detection import dataset as ds
from procan_ros.detection.model import STRIDE, CubeNet, count_parameters, loss_fn, make_targets
from procan_ros.detection.weights import save_weights

DEFAULTS = {"epochs": 9, "batch": 32, "lr": 3e-3, "weight_decay": 5e-4, "seed": 0, "val": 300,
            "threads": 1, "width": [16, 32, 64, 96, 128]}


def _batches(n, batch, rng):
    order = rng.permutation(n)
    for i in range(0, n - batch + 1, batch):
        yield order[i:i + batch]


def _augment(imgs: np.ndarray, boxes, rng):
    """Random flips of a batch (uint8 N, H, W, 3; boxes in input edge px)."""
    n, h, w, _ = imgs.shape
    out_i = imgs.copy()
    out_b = []
    for k in range(n):
        b = boxes[k].copy()
        if rng.random() < 0.5:
            out_i[k] = out_i[k, :, ::-1]
            b[:, [0, 2]] = w - b[:, [2, 0]]
        if rng.random() < 0.5:
            out_i[k] = out_i[k, ::-1, :]
            b[:, [1, 3]] = h - b[:, [3, 1]]
        out_b.append(b)
    return out_i, out_b


def _to_tensor(imgs: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(imgs.transpose(0, 3, 1, 2))).float().div_(255.0)


def validate(model, images, boxes, batch=64):
    """Mean loss and quick figures (AP@0.5, median centre error in input px) on a held-out part."""
    from procan_ros.detection.evaluate import average_precision, match
    from procan_ros.detection.model import decode

    model.eval()
    h, w = images.shape[1:3]
    dets, losses = [], []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            x = _to_tensor(images[i:i + batch])
            out = model(x)
            ht, tb, wb = make_targets(boxes[i:i + batch], h // STRIDE, w // STRIDE)
            losses.append(float(loss_fn(out, ht, tb, wb)[0]))
            dets += decode(out, 0.05, 0.5)
    model.train()
    ap50 = average_precision(dets, boxes, 0.5)
    m = match(dets, boxes, 0.3)
    ce = float(np.median(m["centre_err"])) if len(m["centre_err"]) else float("nan")
    return {"loss": float(np.mean(losses)), "ap50": ap50, "median_centre_err_input_px": ce}


def train(data_dir: str, out: str, epochs: int = DEFAULTS["epochs"], batch: int = DEFAULTS["batch"],
          lr: float = DEFAULTS["lr"], weight_decay: float = DEFAULTS["weight_decay"], seed: int = DEFAULTS["seed"],
          val: int = DEFAULTS["val"], threads: int = DEFAULTS["threads"], limit: int | None = None,
          command: str = "", log=print) -> dict:
    epochs = DEFAULTS["epochs"] if epochs is None else int(epochs)
    batch = DEFAULTS["batch"] if batch is None else int(batch)
    lr = DEFAULTS["lr"] if lr is None else float(lr)
    weight_decay = DEFAULTS["weight_decay"] if weight_decay is None else float(weight_decay)
    seed = DEFAULTS["seed"] if seed is None else int(seed)
    val = DEFAULTS["val"] if val is None else int(val)
    threads = DEFAULTS["threads"] if threads is None else int(threads)
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    t0 = time.time()
    images, boxes_px, meta = ds.load_set(data_dir, limit)
    n_all, h, w = images.shape[:3]
    if h % 32 or w % 32:
        raise ValueError(f"stored images are {w}x{h}; the input size must be a multiple of 32")
    boxes = [b + 0.5 for b in boxes_px]             # centre-convention px -> input edge px
    n_train = n_all - val
    tr_i, tr_b = images[:n_train], boxes[:n_train]
    va_i, va_b = images[n_train:], boxes[n_train:]
    log(f"loaded {n_all} images {w}x{h} from {data_dir} in {time.time() - t0:.0f} s "
        f"({n_train} train, {val} val)")
    model = CubeNet(DEFAULTS["width"])
    log(f"CubeNet: {count_parameters(model)} parameters")
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    steps_per_epoch = n_train // batch
    total = epochs * steps_per_epoch
    warm = max(1, int(0.05 * total))

    def lr_at(step):
        if step < warm:
            return lr * (step + 1) / warm
        p = (step - warm) / max(1, total - warm)
        return lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * p)))

    recipe = {"command": command, "data": str(data_dir), "data_meta": {k: meta[k] for k in
              ("generator_version", "split", "seed", "n", "store_size")},
              "epochs": epochs, "batch": batch, "lr": lr, "weight_decay": weight_decay, "seed": seed,
              "val": val, "threads": threads, "input_size": [w, h], "augment": "hflip, vflip"}
    step = 0
    history = []
    t_train = time.time()
    for epoch in range(epochs):
        te = time.time()
        run = {"heat": 0.0, "giou": 0.0, "l1": 0.0}
        k = 0
        for idx in _batches(n_train, batch, rng):
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            imgs, bxs = _augment(tr_i[idx], [tr_b[j] for j in idx], rng)
            ht, tb, wb = make_targets(bxs, h // STRIDE, w // STRIDE)
            pred = model(_to_tensor(imgs))
            loss, parts = loss_fn(pred, ht, tb, wb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            k += 1
            for key in run:
                run[key] += parts[key]
            if step % 50 == 0:
                rate = step * batch / (time.time() - t_train)
                log(f"  epoch {epoch + 1}/{epochs} step {step}/{total} loss heat {run['heat'] / k:.3f} "
                    f"giou {run['giou'] / k:.3f} l1 {run['l1'] / k:.3f}  {rate:.1f} img/s, "
                    f"eta {(total - step) * batch / rate / 60:.1f} min")
        v = validate(model, va_i, va_b) if val else {}
        entry = {"epoch": epoch + 1, "seconds": round(time.time() - te, 1),
                 **{f"train_{k2}": round(v2 / max(1, k), 4) for k2, v2 in run.items()},
                 **{f"val_{k2}": round(v2, 4) for k2, v2 in v.items()}}
        history.append(entry)
        log(f"epoch {epoch + 1}: {json.dumps(entry)}")
        recipe_now = {**recipe, "epochs_done": epoch + 1,
                      "train_seconds": round(time.time() - t_train, 1)}
        save_weights(out, model, (w, h), recipe_now, {"history": history})
    log(f"trained in {(time.time() - t_train) / 60:.1f} min; weights {out}")
    return {"history": history, "train_seconds": time.time() - t_train}
