"""Shipped detector weights: file format, saving and the checked loader.

A weights file is a ``torch.save`` dict (loaded with ``weights_only=True``, so a file cannot run
code) with these keys:

* ``format`` = ``"procan-cubesat-detector"``, ``format_version`` = 1;
* ``model`` = ``"cubenet"``, ``model_version`` (must equal :data:`model.MODEL_VERSION`; 2 = the
  one-stage network plus the edge refiner, 1 = the one-stage network alone, only read by
  :func:`load_backbone_state`),
  ``width`` (channel widths), ``input_size`` ([W, H] px the network was trained at);
* ``state_dict`` (the un-fused CubeNet parameters and BN statistics);
* ``recipe`` (the training command and settings), ``metrics`` (figures at save time), ``created``.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch

from procan_ros.detection.model import MODEL_NAME, MODEL_VERSION, CubeNet

FORMAT = "procan-cubesat-detector"
FORMAT_VERSION = 1
DEFAULT_WEIGHTS = "cubesat_detector_v2.pt"
HOW_TO_GET = ("the shipped weights are models/cubesat_detector_v2.pt in the procan_ros repository "
              "(share/procan_ros/models/ when installed); restore them with `git checkout -- models/` or "
              "reproduce them with `./procan detector-data` then `./procan train-detector` (README, "
              "section 'CubeSat detector')")


class WeightsError(RuntimeError):
    """Missing, unreadable or incompatible weights; the message says how to get good ones."""


def default_weights_path() -> Path:
    from procan_ros.resources import share_dir
    return share_dir() / "models" / DEFAULT_WEIGHTS


def save_weights(path: str | os.PathLike, model: CubeNet, input_size, recipe: dict, metrics: dict) -> None:
    import time
    blob = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": MODEL_NAME,
            "model_version": MODEL_VERSION, "width": list(model.width), "input_size": list(input_size),
            "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "recipe": recipe, "metrics": metrics, "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load_weights(path: str | os.PathLike | None = None):
    """(CubeNet in eval mode, metadata dict). Raises WeightsError naming the problem."""
    path = Path(path) if path else default_weights_path()
    if not path.is_file():
        raise WeightsError(f"detector weights not found: {path}; {HOW_TO_GET}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, not a torch file, pickled code, ...
        reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
        if "weights only load failed" in reason.lower():
            reason = "not a plain tensor file (torch.load weights_only refused it)"
        raise WeightsError(f"detector weights {path} are unreadable ({type(exc).__name__}: {reason}); "
                           f"{HOW_TO_GET}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise WeightsError(f"{path} is not a procan CubeSat detector weights file (format "
                           f"{blob.get('format') if isinstance(blob, dict) else type(blob).__name__!r}); {HOW_TO_GET}")
    if blob.get("format_version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: weights format version {blob.get('format_version')}, this code reads "
                           f"{FORMAT_VERSION}; {HOW_TO_GET}")
    if blob.get("model") != MODEL_NAME or blob.get("model_version") != MODEL_VERSION:
        raise WeightsError(f"{path}: model {blob.get('model')!r} version {blob.get('model_version')}, this code "
                           f"builds {MODEL_NAME!r} version {MODEL_VERSION}; {HOW_TO_GET}")
    try:
        model = CubeNet(blob["width"])
        model.load_state_dict(blob["state_dict"], strict=True)
        size = [int(x) for x in blob["input_size"]]
    except Exception as exc:
        raise WeightsError(f"{path}: weights do not fit the model ({type(exc).__name__}: {exc}); {HOW_TO_GET}") from None
    for t in blob["state_dict"].values():
        if t.is_floating_point() and not torch.isfinite(t).all():
            raise WeightsError(f"{path}: weights contain NaN or inf; {HOW_TO_GET}")
    model.eval()
    meta = {k: v for k, v in blob.items() if k != "state_dict"}
    meta["input_size"] = size
    meta["path"] = str(path)
    return model, meta


def load_backbone_state(path: str | os.PathLike) -> dict:
    """The one-stage layers' state dict (no ``refiner.*``) of a version-1 or version-2 weights file:
    the starting point of ``procan train-detector --backbone`` (stage 2 only)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"backbone weights not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(f"backbone weights {path} are unreadable ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or blob.get("format_version") != FORMAT_VERSION \
            or blob.get("model") != MODEL_NAME or blob.get("model_version") not in (1, MODEL_VERSION):
        raise WeightsError(f"{path} is not a procan CubeSat detector weights file of model version 1 or "
                           f"{MODEL_VERSION}")
    return {"state_dict": {k: v for k, v in blob["state_dict"].items() if not k.startswith("refiner.")},
            "width": blob["width"], "recipe": blob.get("recipe", {}), "metrics": blob.get("metrics", {}),
            "model_version": blob["model_version"]}
