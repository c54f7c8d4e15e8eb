"""Training of CubeNet from scratch on a generated YOLO set (``procan train-detector``).

Two stages in one seeded run: stage 1 the one-stage network (below), stage 2 the edge refiner
(:func:`train_refiner`, :mod:`.refine`) on the frozen stage-1 network.

Recipe (the shipped weights; see :data:`DEFAULTS`): the ``train`` split (seed 1, 8000 images),
stored at the input size 320 × 192; the last 300 images are held out for monitoring; 9 epochs,
AdamW (lr 3e-3, weight decay 5e-4), batch 32, cosine schedule with 5 % warm-up, random
horizontal/vertical flips (the cage and the cube are symmetric under both), ``torch`` seeded,
``torch.set_num_threads(1)`` (38 min on the shared 2-core machine; with 2 threads on
oversubscribed cores OpenMP ran 7× slower). A checkpoint is written after every epoch (so a run that is
stopped still leaves usable weights); the final weights carry the recipe and the validation
figures. Deterministic for a given seed, thread count and torch build (two short runs gave
bit-identical weights; the full 38-min run was not repeated). The refiner's layers are created
after the one-stage layers and take no part in stage 1, so stage 1 of model version 2 gives the
same one-stage weights as version 1 for a seed (checked bit for bit on a short run).

Stage 2 (:data:`REFINE_DEFAULTS`): the stage-1 network's best box (IoU ≥ 0.5) on every training
image, each edge jittered by N(0, 0.7 px) — or, for 30 % of the samples and for images it
missed, the true box jittered by N(0, 2 px) — gives four strips per image per epoch, targets
the true edges; 12 epochs, AdamW lr 2e-3, batch 256, cosine, smooth-L1 loss, random mirroring
along the edge (≈ 5 min on one core).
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


def warmup_cosine(lr: float, total: int):
    """Learning rate per step (0 … ``total`` − 1): linear warm-up over the first 5 % of the steps,
    then a cosine decay to 2 % of ``lr``."""
    warm = max(1, int(0.05 * total))

    def lr_at(step: int) -> float:
        if step < warm:
            return lr * (step + 1) / warm
        p = (step - warm) / max(1, total - warm)
        return lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * p)))
    return lr_at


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
          command: str = "", refine_epochs: int | None = None, backbone: str | None = None,
          log=print) -> dict:
    """Stage 1 (the one-stage network, ``epochs``) then stage 2 (the edge refiner, ``refine_epochs``;
    0 = skip). ``backbone``: take the stage-1 layers from this weights file (version 1 or 2)
    instead of training them (stage 2 only)."""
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
    log(f"CubeNet: {count_parameters(model)} parameters ({count_parameters(model.refiner)} in the refiner)")
    if backbone:
        return _stage2_from_backbone(model, backbone, data_dir, out, images, boxes, val, threads, seed,
                                     refine_epochs, command, time.time() - t0, log)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    steps_per_epoch = n_train // batch
    total = epochs * steps_per_epoch
    lr_at = warmup_cosine(lr, total)

    recipe = {"command": command, "data": str(data_dir), "data_meta": {k: meta[k] for k in
              ("generator_version", "split", "seed", "n", "store_size")},
              "epochs": epochs, "batch": batch, "lr": lr, "weight_decay": weight_decay, "seed": seed,
              "val": val, "threads": threads, "input_size": [w, h], "augment": "hflip, vflip"}
    step = 0
    history = []
    recipe_now = recipe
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
    stage1_s = time.time() - t_train
    log(f"stage 1 trained in {stage1_s / 60:.1f} min; weights {out}")
    result = {"history": history, "train_seconds": stage1_s}
    if refine_epochs != 0:
        recipe_now = {**recipe_now, "stage1_seconds": round(stage1_s, 1)}
        r2 = train_refiner(model, data_dir, out, refine_epochs, seed=seed, val=val, threads=threads,
                           recipe=recipe_now, metrics={"history": history}, images=images, boxes=boxes, log=log)
        result["refine_history"] = r2["history"]
        result["train_seconds"] = stage1_s + r2["train_seconds"]
        log(f"stages 1 + 2 trained in {result['train_seconds'] / 60:.1f} min; weights {out}")
    return result


def _stage2_from_backbone(model, backbone, data_dir, out, images, boxes, val, threads, seed, refine_epochs,
                          command, load_s, log):
    import hashlib

    from procan_ros.detection.weights import load_backbone_state

    b = load_backbone_state(backbone)
    if list(b["width"]) != list(model.width):
        raise ValueError(f"{backbone}: channel widths {b['width']} differ from {model.width}")
    missing, unexpected = model.load_state_dict(b["state_dict"], strict=False)
    if unexpected or any(not k.startswith("refiner.") for k in missing):
        raise ValueError(f"{backbone}: state dict does not fit the one-stage layers")
    sha = hashlib.sha256(open(backbone, "rb").read()).hexdigest()
    log(f"stage 1 taken from {backbone} (model version {b['model_version']}, sha256 {sha[:12]}…, "
        f"its recipe: {b['recipe'].get('command', '?')})")
    stage1 = {k: v for k, v in b["recipe"].items() if not k.startswith("refine")}
    recipe = {**stage1, "command": command, "stage1_from": {"file": str(backbone), "sha256": sha,
              "model_version": b["model_version"], "command": b["recipe"].get("command")}}
    r2 = train_refiner(model, data_dir, out, refine_epochs, seed=seed, val=val, threads=threads, recipe=recipe,
                       metrics={"history": b["metrics"].get("history", [])}, images=images, boxes=boxes, log=log)
    return {"history": b["metrics"].get("history", []), "refine_history": r2["history"],
            "train_seconds": r2["train_seconds"]}


# ----------------------------------------------------------------------------- stage 2: edge refiner

REFINE_DEFAULTS = {"refine_epochs": 12, "refine_batch": 256, "refine_lr": 2e-3, "refine_jitter_px": 0.7,
                   "refine_gt_share": 0.3, "refine_gt_jitter_px": 2.0}


def coarse_boxes(model, images, boxes, batch=64):
    """Per image the one-stage box (input edge px) that best matches (IoU ≥ 0.5) its ground-truth
    box, or None (no match / no CubeSat)."""
    import copy

    from procan_ros.detection.model import box_iou_np, decode, fuse_bn

    model = fuse_bn(copy.deepcopy(model)).eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            dets = decode(model(_to_tensor(images[i:i + batch])), 0.05, 0.5)
            for d, g in zip(dets, boxes[i:i + batch]):
                if len(g) == 0 or len(d) == 0:
                    out.append(None)
                    continue
                iou = box_iou_np(d[:, :4].astype(np.float64), g[:1].astype(np.float64))[:, 0]
                j = int(np.argmax(iou))
                out.append(d[j, :4].astype(np.float64) if iou[j] >= 0.5 else None)
    return out


def _refine_inputs(images, gts, coarse, rng, jitter, gt_share, gt_jitter):
    """Strips and targets for one pass over the images that contain a CubeSat."""
    from procan_ros.detection.refine import extract_strips, target_offsets

    xs, ys = [], []
    for img, g, c in zip(images, gts, coarse):
        if len(g) == 0:
            continue
        g = g[:1]
        if c is None or rng.random() < gt_share:
            b = g[0] + rng.normal(0, gt_jitter, 4)
        else:
            b = c + rng.normal(0, jitter, 4)
        b = b[None]
        xs.append(extract_strips(img, b))
        ys.append(target_offsets(b, g))
    return np.concatenate(xs), np.concatenate(ys)


def train_refiner(model, data_dir: str, out: str, epochs: int | None = None, batch: int | None = None,
                  lr: float | None = None, seed: int = 0, val: int = DEFAULTS["val"], threads: int = 1,
                  limit: int | None = None, recipe: dict | None = None, metrics: dict | None = None,
                  images=None, boxes=None, log=print) -> dict:
    """Train ``model.refiner`` (the backbone frozen) on the training set and save the whole model."""
    from procan_ros.detection.refine import HALF, refine_boxes

    epochs = REFINE_DEFAULTS["refine_epochs"] if epochs is None else int(epochs)
    batch = REFINE_DEFAULTS["refine_batch"] if batch is None else int(batch)
    lr = REFINE_DEFAULTS["refine_lr"] if lr is None else float(lr)
    torch.set_num_threads(threads)
    torch.manual_seed(seed + 1)
    rng = np.random.default_rng([seed, 2])
    t0 = time.time()
    if images is None:
        images, boxes_px, _ = ds.load_set(data_dir, limit)
        boxes = [b + 0.5 for b in boxes_px]
        log(f"refiner: loaded {len(images)} images in {time.time() - t0:.0f} s")
    h, w = images.shape[1:3]
    n_train = len(images) - val
    coarse = coarse_boxes(model, images, boxes)
    log(f"refiner: one-stage boxes of {len(images)} images in {time.time() - t0:.0f} s "
        f"({sum(c is not None for c in coarse)} matched)")
    ref = model.refiner
    for p in model.parameters():
        p.requires_grad_(False)
    for p in ref.parameters():
        p.requires_grad_(True)
    opt = torch.optim.AdamW(ref.parameters(), lr=lr, weight_decay=1e-4)
    kw = dict(jitter=REFINE_DEFAULTS["refine_jitter_px"], gt_share=REFINE_DEFAULTS["refine_gt_share"],
              gt_jitter=REFINE_DEFAULTS["refine_gt_jitter_px"])
    n_pos = sum(len(b) > 0 for b in boxes[:n_train])
    steps_per_epoch = max(1, 4 * n_pos // batch)
    total = epochs * steps_per_epoch
    lr_at = warmup_cosine(lr, total)

    def val_err():
        """Median centre error (input px) on the held-out images: one-stage vs refined."""
        e0, e1 = [], []
        ref.eval()
        for img, g, c in zip(images[n_train:], boxes[n_train:], coarse[n_train:]):
            if c is None:
                continue
            r = refine_boxes(ref, img, c[None].astype(np.float32))[0]
            for b, e in ((c, e0), (r, e1)):
                e.append(math.hypot((b[0] + b[2] - g[0, 0] - g[0, 2]) / 2, (b[1] + b[3] - g[0, 1] - g[0, 3]) / 2))
        ref.train()
        return float(np.median(e0)) if e0 else float("nan"), float(np.median(e1)) if e1 else float("nan")

    history = []
    step = 0
    t_train = time.time()
    base, _ = val_err() if val else (float("nan"), None)
    log(f"refiner: held-out median centre error of the one-stage boxes {base:.3f} input px")
    ref.train()
    for epoch in range(epochs):
        te = time.time()
        x, y = _refine_inputs(images[:n_train], boxes[:n_train], coarse[:n_train], rng, **kw)
        y = np.clip(y, -(HALF - 0.5), HALF - 0.5)
        order = rng.permutation(len(x))
        run, k = 0.0, 0
        for i in range(0, len(order) - batch + 1, batch):
            if step >= total:
                break
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            idx = order[i:i + batch]
            xb = torch.from_numpy(x[idx])
            flip = torch.from_numpy(rng.random(len(idx)) < 0.5)
            xb[flip] = xb[flip].flip(2)                     # along-edge mirror
            pred = ref(xb)
            loss = torch.nn.functional.smooth_l1_loss(pred, torch.from_numpy(y[idx]), beta=0.25)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            k += 1
            run += float(loss.detach())
        _, v = val_err() if val else (None, float("nan"))
        entry = {"refine_epoch": epoch + 1, "seconds": round(time.time() - te, 1),
                 "train_loss": round(run / max(1, k), 4), "val_median_centre_err_input_px": round(v, 4),
                 "val_one_stage_median_centre_err_input_px": round(base, 4)}
        history.append(entry)
        log(f"refiner epoch {epoch + 1}: {json.dumps(entry)}")
        rec = {**(recipe or {}), "refine_epochs": epochs, "refine_batch": batch, "refine_lr": lr,
               **{k2: REFINE_DEFAULTS[k2] for k2 in ("refine_jitter_px", "refine_gt_share", "refine_gt_jitter_px")},
               "refine_epochs_done": epoch + 1, "refine_seconds": round(time.time() - t_train, 1)}
        m = {**(metrics or {}), "refine_history": history}
        save_weights(out, model, (w, h), rec, m)
    for p in model.parameters():
        p.requires_grad_(True)
    model.eval()
    log(f"refiner trained in {(time.time() - t_train) / 60:.1f} min; weights {out}")
    return {"history": history, "train_seconds": time.time() - t_train}
