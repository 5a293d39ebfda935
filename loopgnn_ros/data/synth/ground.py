"""Procedural ground: grass and dirt tiles, composed over a world's track raster."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.synth.texture_ops import modulate as _modulate

__all__ = ["GROUND_CELL_M", "GROUND_TEXEL_M", "compose_ground", "make_ground_tile"]

#: Ground tiles cover cells of this size; composed ground textures have this many metres per texel.
GROUND_CELL_M = 4.0
GROUND_TEXEL_M = GROUND_CELL_M / 128

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


def make_ground_tile(kind: str, seed: int, size: int = 256) -> U8:
    """Return an RGB ground tile (``grass`` or ``dirt``) of ``size x size`` texels (about 1.5 cm each)."""
    rng = np.random.default_rng([seed & 0xFFFFFFFF, 7 if kind == "grass" else 11])
    img = np.empty((size, size, 3), np.float32)
    if kind == "grass":
        img[:] = (70, 105, 45)
        _modulate(img, rng, 64, 0.18)
        n = size * size // 20
        xs, ys = rng.integers(0, size, n), rng.integers(0, size, n)
        ang = rng.uniform(0, np.pi, n)
        length = rng.uniform(2, 7, n)
        shade = rng.uniform(0.5, 1.5, n)
        for x, y, a, ln, s in zip(xs, ys, ang, length, shade, strict=True):
            c = (float(60 * s), float(110 * s), float(40 * s))
            cv2.line(img, (int(x), int(y)), (int(x + ln * np.cos(a)), int(y + ln * np.sin(a))), c, 1)
        for _ in range(int(rng.integers(10, 40))):  # flowers, clover, dead leaves
            palette = [(230, 220, 90), (240, 240, 240), (140, 90, 50)]
            dot = tuple(float(v) for v in palette[int(rng.integers(0, 3))])
            cv2.circle(
                img,
                (int(rng.integers(0, size)), int(rng.integers(0, size))),
                int(rng.integers(1, 4)),
                dot,
                -1,
            )
    else:
        img[:] = (128, 108, 82)
        _modulate(img, rng, 48, 0.22)
        n = size * size // 60
        xs, ys = rng.integers(0, size, n), rng.integers(0, size, n)
        rad = rng.uniform(1, 4.5, n)
        grey = rng.uniform(70, 200, n)
        for x, y, r, g in zip(xs, ys, rad, grey, strict=True):
            axes = (int(r), max(1, int(r * 0.7)))
            col = (float(g), float(g * 0.95), float(g * 0.85))
            cv2.ellipse(img, (int(x), int(y)), axes, float(rng.uniform(0, 180)), 0, 360, col, -1)
            cv2.circle(
                img, (int(x - r / 3), int(y - r / 3)), max(1, int(r / 3)), (min(255.0, g * 1.3),) * 3, -1
            )
    target = np.array((68.0, 100.0, 45.0) if kind == "grass" else (125.0, 108.0, 85.0), np.float32)
    img *= target / img.reshape(-1, 3).mean(axis=0)  # same mean everywhere: no visible cell grid
    return np.clip(img, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=4)
def _ground_tiles(kind: str, px: int) -> tuple[U8, ...]:
    """Return the 8 shared ground tiles of ``kind`` at ``px x px`` (cached, read-only)."""
    out: list[U8] = []
    for t in range(8):
        small = cv2.resize(make_ground_tile(kind, 1000 + t), (px, px), interpolation=cv2.INTER_AREA)
        tile = np.asarray(small, np.uint8)
        tile.setflags(write=False)
        out.append(tile)
    return tuple(out)


def compose_ground(dirt: F32, resolution: float, seed: int) -> U8:
    """Return the RGB ground texture (``GROUND_TEXEL_M`` per texel) over the area of the ``dirt`` raster.

    Every ``GROUND_CELL_M`` cell shows one of 8 grass and 8 dirt tiles (shared by every world), hashed from
    ``seed`` and the cell, in one of 4 rotations, blended by the track weight ``dirt`` (1 = dirt).
    """
    px = round(GROUND_CELL_M / GROUND_TEXEL_M)
    tiles = {kind: _ground_tiles(kind, px) for kind in ("grass", "dirt")}
    extent = np.array(dirt.shape[::-1]) * resolution
    nx, ny = (int(np.ceil(e / GROUND_CELL_M)) for e in extent)
    scale = GROUND_TEXEL_M / resolution
    weight = cv2.resize(
        (dirt * 255).astype(np.uint8),
        (int(dirt.shape[1] / scale), int(dirt.shape[0] / scale)),
        interpolation=cv2.INTER_LINEAR,
    )
    weight = np.pad(
        weight, ((0, max(0, ny * px - weight.shape[0])), (0, max(0, nx * px - weight.shape[1]))), mode="edge"
    )
    rng = np.random.default_rng([seed & 0xFFFFFFFF, 5])
    variants = {kind: np.stack([np.rot90(t, r) for t in tiles[kind] for r in range(4)]) for kind in tiles}
    layers = []
    for kind in ("grass", "dirt"):
        pick = rng.integers(0, len(variants[kind]), (ny, nx))
        big = variants[kind][pick]  # [ny x nx x px x px x 3]
        layers.append(big.transpose(0, 2, 1, 3, 4).reshape(ny * px, nx * px, 3))
    out, dirt_layer = layers
    weight = weight[: ny * px, : nx * px]
    for r0 in range(0, ny * px, px):
        wgt = weight[r0 : r0 + px]
        if not wgt.any():
            continue
        a = wgt.astype(np.uint16)[..., None]
        band = out[r0 : r0 + px].astype(np.uint16) * (255 - a) + dirt_layer[r0 : r0 + px] * a
        out[r0 : r0 + px] = (band // 255).astype(np.uint8)
    return out
