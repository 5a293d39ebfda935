"""Painting primitives of the procedural textures: value noise, tints, modulation, blocks, text."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["blocks", "fractal_noise", "modulate", "text", "tint"]

F32 = npt.NDArray[np.float32]
Rgb = tuple[int, int, int]


def fractal_noise(
    rng: np.random.Generator, height: int, width: int, cell: int, *, octaves: int = 4, aspect: float = 1.0
) -> F32:
    """Return multi-octave value noise ``[height x width]`` with zero mean and unit deviation.

    Args:
        rng: random source.
        height: output rows in texels.
        width: output columns in texels.
        cell: grid spacing of the coarsest octave in texels.
        octaves: number of octaves (each halves the cell and the amplitude).
        aspect: horizontal stretch of the grid (> 1 gives vertically streaked noise when < 1).
    """
    total = np.zeros((height, width), np.float32)
    amp = 1.0
    c = max(1, cell)
    for _ in range(octaves):
        cx = max(1, round(c * aspect))
        gh, gw = height // c + 3, width // cx + 3
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        up = cv2.resize(grid, (gw * cx, gh * c), interpolation=cv2.INTER_LINEAR)
        total += amp * up[c : c + height, cx : cx + width]
        amp *= 0.55
        c = max(1, c // 2)
    std = float(total.std()) or 1.0
    return (total - float(total.mean())) / std


def tint(base: Rgb, rng: np.random.Generator, spread: float) -> npt.NDArray[np.float32]:
    """Return ``base`` with each channel scaled by ``1 + spread * N(0, 1)``, clipped to 0..255."""
    return np.clip(np.asarray(base, np.float32) * (1.0 + spread * rng.standard_normal(3)), 0, 255).astype(
        np.float32
    )


def modulate(img: F32, rng: np.random.Generator, cell: int, strength: float) -> None:
    """Multiply ``img`` in place by ``1 + strength * fractal noise`` of grid ``cell``."""
    h, w = img.shape[:2]
    img *= (1.0 + strength * fractal_noise(rng, h, w, cell, octaves=5))[..., None]


def blocks(
    img: F32, rng: np.random.Generator, size: tuple[int, int], colours: tuple[Rgb, Rgb], spread: float
) -> None:
    """Fill ``img`` with a running-bond block pattern (bricks, stone blocks) of ``size = (w, h)`` texels."""
    bw, bh = size
    colour, gap = colours
    h, w = img.shape[:2]
    ys, xs = np.arange(h)[:, None], np.arange(w)[None, :]
    row = ys // bh
    shifted = xs + (row % 2) * (bw // 2)
    col = shifted // bw
    n_rows, n_cols = h // bh + 2, w // bw + 3
    table = np.clip(
        np.asarray(colour, np.float32) * (1.0 + spread * rng.standard_normal((n_rows, n_cols, 1)))
        + 3.0 * rng.standard_normal((n_rows, n_cols, 3)),
        0,
        255,
    ).astype(np.float32)
    img[:] = table[row, col]
    mortar = ((ys % bh) < max(1, bh // 7)) | ((shifted % bw) < max(1, bw // 12))
    img[mortar] = np.asarray(gap, np.float32) * (0.9 + 0.2 * rng.random())


def text(img: F32, text: str, org: tuple[int, int], scale: float, colour: Rgb | tuple[float, ...]) -> None:
    """Draw ``text`` on a float image (``cv2.putText`` only draws on 8-bit images)."""
    thickness = max(1, int(scale * 2))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, thickness)
    h, w = img.shape[:2]
    x0, y0 = max(0, org[0] - 2), max(0, org[1] - th - 2)
    x1, y1 = min(w, org[0] + tw + 2), min(h, org[1] + base + 2)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.putText(
        mask, text, (org[0] - x0, org[1] - y0), cv2.FONT_HERSHEY_DUPLEX, scale, 255, thickness, cv2.LINE_AA
    )
    alpha = mask.astype(np.float32)[..., None] / 255.0
    crop = img[y0:y1, x0:x1]
    crop += alpha * (np.asarray(colour, np.float32) - crop)
