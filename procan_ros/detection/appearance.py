"""Appearance randomisation for the detector's synthetic data: CubeSat texture variants,
backgrounds, lighting and sensor effects.

Every random choice takes a ``numpy.random.Generator`` so the data is deterministic by seed.
Pools per split: ``train``/``test`` draw from the *training* pools, ``shifted`` from pools held
out of training (other face textures, other backgrounds, harsher/coloured light, stronger sensor
effects), to measure generalisation.

Images are RGB uint8 (H, W, 3). Lighting is expressed in PyBullet TinyRenderer terms
(``lightDirection`` in the world frame, ambient/diffuse/specular coefficients, light colour).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple

import cv2
import numpy as np

from procan_ros.cubesat_texture import face_texture

TILE = 256                      # px per face in the texture atlas
ATLAS_COLS, ATLAS_ROWS = 3, 2   # face k -> tile (k % 3, k // 3)

# --------------------------------------------------------------------------- face textures


def _rails(img: np.ndarray, colour, rail: int) -> None:
    img[:rail, :] = colour
    img[-rail:, :] = colour
    img[:, :rail] = colour
    img[:, -rail:] = colour


def _cells_face(size: int, cell, edge, rail_c, frame, n_cols: int, n_rows: int, rng=None,
                bars: int = 5) -> np.ndarray:
    img = np.empty((size, size, 3), np.uint8)
    img[:] = frame
    rail = max(2, size // 12)
    _rails(img, rail_c, rail)
    margin = rail + max(1, size // 40)
    inner = size - 2 * margin
    gap = max(2, size // 40)
    cw = (inner - (n_cols - 1) * gap) // n_cols
    ch = (inner - (n_rows - 1) * gap) // n_rows
    for i in range(n_rows):
        for j in range(n_cols):
            y0 = margin + i * (ch + gap)
            x0 = margin + j * (cw + gap)
            c = img[y0:y0 + ch, x0:x0 + cw]
            c[:] = cell
            for k in range(1, bars + 1):
                y = int(k * ch / (bars + 1))
                c[y:y + 1, :] = edge
            c[:, cw // 2:cw // 2 + 1] = edge
    return img


def _foil_face(size: int, base, rail_c, seed: int) -> np.ndarray:
    """Crinkled MLI foil (gold or silver) between rails."""
    r = np.random.default_rng(seed)
    low = r.normal(0, 1, (size // 16, size // 16)).astype(np.float32)
    crinkle = cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC)
    crinkle += 0.5 * cv2.resize(r.normal(0, 1, (size // 4, size // 4)).astype(np.float32), (size, size))
    shade = 1.0 + 0.18 * np.tanh(crinkle)
    img = np.clip(np.asarray(base, np.float32)[None, None, :] * shade[..., None], 0, 255).astype(np.uint8)
    _rails(img, rail_c, max(2, size // 12))
    return img


def _port_face(size: int, panel, rail_c, accent) -> np.ndarray:
    """A face with a camera lens / connector port and a PCB-green panel."""
    img = np.empty((size, size, 3), np.uint8)
    img[:] = panel
    _rails(img, rail_c, max(2, size // 12))
    c = size // 2
    cv2.circle(img, (c, c), size // 6, (25, 25, 25), -1)
    cv2.circle(img, (c, c), size // 10, (60, 70, 90), -1)
    cv2.circle(img, (c, c), size // 6, (150, 150, 150), 2)
    cv2.rectangle(img, (size // 6, size - size // 4), (size // 3, size - size // 6), accent, -1)
    cv2.rectangle(img, (2 * size // 3, size // 6), (5 * size // 6, size // 4), accent, -1)
    return img


def _face_library() -> Dict[str, np.ndarray]:
    s = TILE
    lib = {
        "cells2_default": face_texture(s, "default"),
        "cells2_black_rails": face_texture(s, "black_rails"),
        "cells4_purple": _cells_face(s, (45, 25, 80), (100, 80, 140), (170, 170, 175), (50, 50, 55), 2, 2),
        "cells2_navy_gold_rails": _cells_face(s, (15, 20, 60), (60, 70, 110), (190, 160, 80), (40, 40, 45), 2, 1),
        "foil_gold": _foil_face(s, (205, 160, 60), (170, 170, 175), 11),
        "port_pcb": _port_face(s, (30, 90, 45), (170, 170, 175), (200, 200, 200)),
        # held out of training (shifted split only)
        "white_paint_small_cells": _cells_face(s, (25, 30, 70), (70, 80, 120), (90, 90, 95), (225, 225, 220), 1, 1),
        "copper_cells_black": _cells_face(s, (120, 55, 35), (170, 110, 80), (30, 30, 32), (70, 40, 30), 3, 2, bars=3),
        "foil_silver": _foil_face(s, (185, 185, 195), (40, 40, 45), 23),
    }
    return lib


#: per-split sets of CubeSat looks: each entry is six face-texture names (+x, -x, +y, -y, +z, -z)
TRAIN_LOOKS: Dict[str, Tuple[str, ...]] = {
    "default": ("cells2_default",) * 6,
    "black_rails": ("cells2_black_rails",) * 6,
    "purple_quad": ("cells4_purple",) * 4 + ("port_pcb", "cells4_purple"),
    "navy_gold": ("cells2_navy_gold_rails",) * 5 + ("foil_gold",),
    "mixed_foil": ("cells2_default", "foil_gold", "cells2_default", "port_pcb", "cells2_default", "foil_gold"),
}
SHIFTED_LOOKS: Dict[str, Tuple[str, ...]] = {
    "white_paint": ("white_paint_small_cells",) * 5 + ("port_pcb",),
    "copper_black": ("copper_cells_black",) * 6,
    "silver_mix": ("foil_silver", "copper_cells_black", "foil_silver", "white_paint_small_cells",
                   "foil_silver", "copper_cells_black"),
}


def atlas(faces: Tuple[str, ...], library: Dict[str, np.ndarray]) -> np.ndarray:
    """RGB texture atlas (2·TILE, 3·TILE, 3): face k in tile (column k % 3, row k // 3)."""
    out = np.zeros((ATLAS_ROWS * TILE, ATLAS_COLS * TILE, 3), np.uint8)
    for k, name in enumerate(faces):
        r, c = divmod(k, ATLAS_COLS)
        out[r * TILE:(r + 1) * TILE, c * TILE:(c + 1) * TILE] = library[name]
    return out


def atlas_obj(unit_cube_obj: str) -> str:
    """The shipped unit-cube OBJ (``urdf/cubesat_1u.obj``: same vertices, normals and faces) with
    each face mapped to its own atlas tile instead of the whole texture."""
    lines = [ln for ln in unit_cube_obj.splitlines() if not ln.startswith("vt ")]
    inset = 2.0 / TILE
    vts = []
    for k in range(6):
        r, c = divmod(k, ATLAS_COLS)
        for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
            u = (c + inset + du * (1 - 2 * inset)) / ATLAS_COLS
            # OBJ v runs bottom-up; atlas row 0 is the top of the image
            v = 1.0 - (r + inset + (1 - dv) * (1 - 2 * inset)) / ATLAS_ROWS
            vts.append(f"vt {u:.6f} {v:.6f}")
    out = ["# unit cube with a per-face texture atlas (procan_ros.detection.appearance)"] + vts
    face_no = 0
    for ln in lines:
        if ln.startswith("f "):
            k = face_no // 2
            parts = []
            for token in ln.split()[1:]:
                vi, ti, ni = token.split("/")
                local = (int(ti) - 1) % 4
                parts.append(f"{vi}/{4 * k + local + 1}/{ni}")
            out.append("f " + " ".join(parts))
            face_no += 1
        elif not ln.startswith("#"):
            out.append(ln)
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- backgrounds

TRAIN_BACKGROUNDS = ("black", "stars", "earth_blue", "earth_cloudy")
SHIFTED_BACKGROUNDS = ("earth_desert", "earth_night_glow", "stars_milky")


def _stars(h, w, rng, density, bright=1.0):
    img = np.zeros((h, w), np.float32)
    n = int(density * h * w)
    ys, xs = rng.integers(0, h, n), rng.integers(0, w, n)
    img[ys, xs] = rng.uniform(40, 255, n) * bright
    return cv2.GaussianBlur(img, (3, 3), 0.6)


def _earth(h, w, rng, ocean, land, cloud_amount, atmo, night=False):
    """A planet disc whose limb crosses the image: centre far outside, radius a few image widths."""
    ang = rng.uniform(0, 2 * np.pi)
    radius = rng.uniform(1.5, 5.0) * w
    # limb passes through a random point of the image
    p = np.array([rng.uniform(0, w), rng.uniform(0, h)])
    centre = p - radius * np.array([np.cos(ang), np.sin(ang)])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dist = np.hypot(xx - centre[0], yy - centre[1]) - radius   # < 0 inside the planet
    inside = dist < 0
    sc = 8
    low = rng.random((h // sc + 2, w // sc + 2)).astype(np.float32)
    noise = cv2.resize(cv2.GaussianBlur(low, (0, 0), 1.5), (w, h))
    noise = (noise - noise.min()) / max(1e-6, np.ptp(noise))
    fine = cv2.resize(cv2.GaussianBlur(rng.random((h // 4 + 2, w // 4 + 2)).astype(np.float32), (0, 0), 1.0), (w, h))
    landmask = (noise > 0.62)[..., None]
    surf = np.where(landmask, np.asarray(land, np.float32), np.asarray(ocean, np.float32))
    clouds = np.clip((noise * 0.6 + fine * 0.4 - (1 - cloud_amount)) * 3, 0, 1)[..., None]
    cloud_col = np.array([60, 60, 70] if night else [235, 235, 240], np.float32)
    surf = surf * (1 - clouds) + cloud_col * clouds
    # terminator/shading across the disc
    shade = np.clip(0.35 + 0.65 * np.clip(-dist / (0.4 * radius), 0, 1) ** 0.3, 0, 1)[..., None]
    img = np.where(inside[..., None], surf * shade, 0.0)
    glow = np.exp(-np.abs(dist) / rng.uniform(4, 14))[..., None] * np.asarray(atmo, np.float32)
    return np.clip(img + glow, 0, 255)


def background(style: str, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """RGB uint8 background of ``style`` (seen where the camera ray hits nothing)."""
    if style == "black":
        img = np.zeros((h, w, 3), np.float32) + rng.uniform(0, 8, 3)
    elif style == "stars":
        s = _stars(h, w, rng, rng.uniform(2e-4, 2e-3))
        img = np.repeat(s[..., None], 3, axis=2) + rng.uniform(0, 6, 3)
    elif style == "stars_milky":
        s = _stars(h, w, rng, rng.uniform(4e-3, 1e-2), 1.3)
        band = cv2.resize(rng.random((6, 10)).astype(np.float32), (w, h)) * 60
        img = np.repeat(s[..., None], 3, axis=2) + band[..., None] * np.array([0.8, 0.7, 1.0])
    elif style == "earth_blue":
        img = _earth(h, w, rng, (20, 50, 120), (60, 90, 50), rng.uniform(0.1, 0.4), (80, 140, 255))
    elif style == "earth_cloudy":
        img = _earth(h, w, rng, (25, 60, 130), (90, 100, 70), rng.uniform(0.5, 0.8), (90, 150, 255))
    elif style == "earth_desert":
        img = _earth(h, w, rng, (40, 70, 110), (190, 140, 80), rng.uniform(0.0, 0.3), (200, 170, 255))
    elif style == "earth_night_glow":
        img = _earth(h, w, rng, (8, 10, 20), (20, 18, 10), 0.3, (40, 120, 90), night=True)
        lights = _stars(h, w, rng, 3e-3) * 0.8
        img = img + lights[..., None] * np.array([1.0, 0.8, 0.4])
    else:
        raise ValueError(f"unknown background style {style!r}")
    return np.clip(img, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- lighting, sensor


@dataclass
class Lighting:
    direction: List[float]    # towards the light, world frame (TinyRenderer lightDirection)
    colour: List[float]       # RGB in [0, 1]
    ambient: float
    diffuse: float
    specular: float
    shadow: int


def sample_lighting(rng: np.random.Generator, shifted: bool) -> Lighting:
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if not shifted:
        colour = [1.0, 1.0, 1.0] if rng.random() < 0.6 else list(rng.uniform(0.85, 1.0, 3))
        return Lighting(d.tolist(), colour, float(rng.uniform(0.25, 0.75)), float(rng.uniform(0.3, 0.9)),
                        float(rng.uniform(0.0, 0.3)), 0)
    # held out: harsh low-ambient sun or coloured (Earth-shine) light, strong specular glints
    colour = list(rng.uniform(0.6, 1.0, 3)) if rng.random() < 0.5 else [1.0, 0.85, 0.65]
    return Lighting(d.tolist(), colour, float(rng.uniform(0.08, 0.25)), float(rng.uniform(0.8, 1.2)),
                    float(rng.uniform(0.3, 0.7)), int(rng.random() < 0.5))


@dataclass
class SensorEffects:
    gain: float          # exposure multiplier
    gamma: float
    blur_sigma_px: float  # Gaussian defocus (full-resolution px)
    motion_px: float      # motion-blur length (px), 0 for none
    motion_angle: float   # rad
    noise_std: float      # Gaussian pixel noise (8-bit levels)


def sample_sensor(rng: np.random.Generator, shifted: bool) -> SensorEffects:
    if not shifted:
        return SensorEffects(float(np.exp(rng.uniform(np.log(0.6), np.log(1.6)))), float(rng.uniform(0.85, 1.2)),
                             float(rng.uniform(0, 1.5)) if rng.random() < 0.4 else 0.0,
                             float(rng.uniform(2, 10)) if rng.random() < 0.25 else 0.0,
                             float(rng.uniform(0, np.pi)), float(rng.uniform(1.0, 5.0)))
    return SensorEffects(float(np.exp(rng.uniform(np.log(0.4), np.log(2.2)))), float(rng.uniform(0.75, 1.35)),
                         float(rng.uniform(0.5, 2.5)) if rng.random() < 0.5 else 0.0,
                         float(rng.uniform(4, 16)) if rng.random() < 0.35 else 0.0,
                         float(rng.uniform(0, np.pi)), float(rng.uniform(3.0, 8.0)))


def apply_sensor(img: np.ndarray, fx: SensorEffects, rng: np.random.Generator) -> np.ndarray:
    """Exposure (gain, gamma), defocus and motion blur, then Gaussian pixel noise; RGB uint8."""
    out = img.astype(np.float32) / 255.0
    out = np.clip(out * fx.gain, 0, 1) ** fx.gamma
    if fx.blur_sigma_px > 0.3:
        out = cv2.GaussianBlur(out, (0, 0), fx.blur_sigma_px)
    if fx.motion_px >= 2:
        n = int(round(fx.motion_px)) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = np.cos(fx.motion_angle), np.sin(fx.motion_angle)
        for t in np.linspace(-c, c, 2 * n):
            k[int(round(c + t * dy)), int(round(c + t * dx))] = 1
        out = cv2.filter2D(out, -1, k / k.sum())
    out = out * 255.0 + fx.noise_std * rng.standard_normal(out.shape, dtype=np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


FACE_LIBRARY = None


def face_library() -> Dict[str, np.ndarray]:
    global FACE_LIBRARY
    if FACE_LIBRARY is None:
        FACE_LIBRARY = _face_library()
    return FACE_LIBRARY
