"""Procedural ground: grass and dirt tiles, composed over a world's track raster."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.synth.texture_ops import modulate as _modulate

__all__ = [
    "GROUND_CELL_M",
    "GROUND_TEXEL_M",
    "GroundPatch",
    "apply_ground_patches",
    "compose_ground",
    "make_ground_tile",
]

#: Ground tiles cover cells of this size; composed ground textures have this many metres per texel.
GROUND_CELL_M = 4.0
GROUND_TEXEL_M = GROUND_CELL_M / 128

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GroundPatch:
    """A disc of ground copied by a rigid motion: the ground under a replica district.

    Attributes:
        center: ``(x, y)`` world centre of the disc at its destination.
        radius: disc radius in metres (the copy fades out over its last metre).
        rotation: yaw of the motion from the source to the destination, radians.
        translation: ``(x, y)`` translation of the motion (applied after the rotation about the origin).
        fill: paint the disc with this plain gravel colour (faint noise only) instead of copying: weak
            ground texture, where few keypoints survive.
    """

    center: tuple[float, float]
    radius: float
    rotation: float
    translation: tuple[float, float]
    fill: tuple[int, int, int] | None = None


def apply_ground_patches(texture: U8, origin: F64, patches: tuple[GroundPatch, ...]) -> U8:
    """Return ``texture`` (ground texels from world ``origin``) with every patch copied into place, in order.

    A patch copies the ground as the patches before it left it, so a copy of a filled disc is filled too.
    """
    out = texture.copy()
    texel = GROUND_TEXEL_M
    h, w = texture.shape[:2]
    for patch in patches:
        c, s = np.cos(patch.rotation), np.sin(patch.rotation)
        rot = np.array([[c, -s], [s, c]])
        # destination texel -> world -> source world (inverse motion) -> source texel
        to_world = np.array([[texel, 0.0, origin[0]], [0.0, texel, origin[1]]])
        back = np.hstack([rot.T, (-rot.T @ np.asarray(patch.translation))[:, None]])
        to_texel = np.array([[1 / texel, 0.0, -origin[0] / texel], [0.0, 1 / texel, -origin[1] / texel]])
        affine = to_texel @ np.vstack([back, [0, 0, 1]]) @ np.vstack([to_world, [0, 0, 1]])
        r_px = patch.radius / texel
        cx, cy = (np.asarray(patch.center) - origin) / texel
        x0, x1 = int(max(cx - r_px, 0)), int(min(cx + r_px + 1, w))
        y0, y1 = int(max(cy - r_px, 0)), int(min(cy + r_px + 1, h))
        if x0 >= x1 or y0 >= y1:
            continue
        shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        if patch.fill is not None:
            grain = np.random.default_rng([x0, y0]).normal(0.0, 1.0, (y1 - y0, x1 - x0)).astype(np.float32)
            grain = cv2.GaussianBlur(grain, (0, 0), 3.0) * 12.0  # faint, smooth: few corners
            window = np.clip(np.asarray(patch.fill, np.float32) + grain[..., None], 0, 255).astype(np.uint8)
        else:
            window = cv2.warpAffine(
                out,
                (affine @ shift)[:2],
                (x1 - x0, y1 - y0),
                flags=cv2.INTER_LINEAR + cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REFLECT,
            )
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dist = np.hypot(xx - cx, yy - cy) * texel
        alpha = np.clip(patch.radius - dist, 0.0, 1.0)[..., None]
        region = out[y0:y1, x0:x1].astype(np.float32)
        out[y0:y1, x0:x1] = np.rint(region + alpha * (window.astype(np.float32) - region)).astype(np.uint8)
    return out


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
