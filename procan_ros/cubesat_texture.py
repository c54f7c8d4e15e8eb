"""Face texture of the 1U CubeSat as rendered by the world's camera: solar cells between rails.

``face_texture`` returns an RGB uint8 image applied to every face of the cube: a dark-blue grid of
solar cells (two cells per face, thin silver bus bars), framed by the anodised aluminium rails at the
cube's edges. ``variant`` changes cell colour and rail finish (more variants come with the detector's
synthetic data).
"""
from __future__ import annotations

import numpy as np

VARIANTS = {
    "default": {"cell": (20, 35, 95), "cell_edge": (70, 80, 120), "rail": (175, 175, 180),
                "frame": (60, 60, 65)},
    "black_rails": {"cell": (25, 30, 80), "cell_edge": (90, 95, 140), "rail": (35, 35, 40),
                    "frame": (120, 120, 125)},
}


def face_texture(size: int = 256, variant: str = "default") -> np.ndarray:
    """An RGB (size, size, 3) uint8 texture of one CubeSat face."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown CubeSat texture variant {variant!r}; known: {sorted(VARIANTS)}")
    c = VARIANTS[variant]
    img = np.empty((size, size, 3), np.uint8)
    img[:] = c["frame"]
    rail = max(2, size // 12)            # rails: ~8.5 mm of the 100 mm face
    img[:rail, :] = c["rail"]
    img[-rail:, :] = c["rail"]
    img[:, :rail] = c["rail"]
    img[:, -rail:] = c["rail"]
    margin = rail + max(1, size // 40)
    inner = size - 2 * margin
    gap = max(2, size // 40)
    cell_w = (inner - gap) // 2
    for k in range(2):                   # two solar cells side by side
        x0 = margin + k * (cell_w + gap)
        cell = img[margin:size - margin, x0:x0 + cell_w]
        cell[:] = c["cell"]
        for i in range(1, 6):            # bus bars across the cell
            y = int(i * cell.shape[0] / 6)
            cell[y:y + 1, :] = c["cell_edge"]
        cell[:, cell_w // 2:cell_w // 2 + 1] = c["cell_edge"]
    return img
