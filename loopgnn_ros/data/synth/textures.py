"""Procedural, seeded textures: facade families, occluders and ground tiles.

A *texture family* is a generator plus fixed parameters (colours, block sizes, window layout style).
Every placement of a family is generated from its own instance seed: instances look alike (same colours,
same statistics, so place recognition is fooled) but differ in their fine structure and carry a few unique
details (signs, doors, posters, paint patches) that geometric verification can lock on to.

Textures are ``uint8`` RGBA ``H x W x 4``; alpha is 255 on opaque surfaces.
"""

from __future__ import annotations

import string
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.data.synth.ground import GROUND_CELL_M, GROUND_TEXEL_M, compose_ground, make_ground_tile
from loopgnn_ros.data.synth.texture_ops import blocks as _blocks
from loopgnn_ros.data.synth.texture_ops import fractal_noise
from loopgnn_ros.data.synth.texture_ops import modulate as _modulate
from loopgnn_ros.data.synth.texture_ops import text as _text
from loopgnn_ros.data.synth.texture_ops import tint as _tint

__all__ = [
    "FAMILIES",
    "GROUND_CELL_M",
    "GROUND_TEXEL_M",
    "OCCLUDER_FAMILIES",
    "TextureFamily",
    "compose_ground",
    "fractal_noise",
    "get_family",
    "make_ground_tile",
    "make_texture",
    "texture_size_px",
]

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
Rgb = tuple[int, int, int]


@dataclass(frozen=True)
class TextureFamily:
    """A texture generator with fixed parameters.

    Attributes:
        name: unique family name.
        kind: generator (``brick``, ``plaster``, ``panel``, ``fence``, ``hedge``, ``treeline``,
            ``concrete``, ``shed``, ``person``, ``crate``).
        base: main colour (RGB).
        accent: secondary colour (mortar, frames, shutters, rails).
        block_m: characteristic block size in metres (brick length, plank width, rib spacing, leaf size).
        texel_m: metres per texel at the finest level.
        details: whether placements get unique details (signs, doors, posters).
    """

    name: str
    kind: str
    base: Rgb
    accent: Rgb
    block_m: float
    texel_m: float = 0.03
    details: bool = True


FAMILIES: tuple[TextureFamily, ...] = (
    TextureFamily("brick_red", "brick", (150, 62, 45), (190, 180, 165), 0.40),
    TextureFamily("brick_yellow", "brick", (196, 160, 96), (90, 85, 80), 0.36),
    TextureFamily("plaster_cream", "plaster", (222, 206, 170), (60, 100, 70), 1.0),
    TextureFamily("plaster_grey", "plaster", (168, 170, 172), (150, 50, 40), 1.0),
    TextureFamily("concrete", "concrete", (140, 138, 130), (95, 92, 88), 1.2),
    TextureFamily("shed_metal", "shed", (120, 130, 140), (200, 190, 60), 0.20),
    TextureFamily("container_blue", "panel", (40, 80, 150), (30, 40, 60), 0.30),
    TextureFamily("container_red", "panel", (160, 50, 35), (60, 30, 25), 0.30),
    TextureFamily("container_green", "panel", (55, 110, 60), (35, 45, 35), 0.30),
    TextureFamily("fence_wood", "fence", (140, 100, 60), (90, 65, 40), 0.15),
    TextureFamily("hedge", "hedge", (50, 95, 40), (25, 55, 20), 0.09),
    TextureFamily("treeline", "treeline", (45, 85, 40), (60, 45, 30), 0.12, texel_m=0.05, details=False),
    # weak, repetitive texture (replica aliasing): panels without unique details
    TextureFamily("wall_bare", "bare", (176, 172, 164), (128, 124, 118), 1.5, details=False),
    TextureFamily("hedge_trim", "hedge", (58, 100, 46), (30, 58, 24), 0.09, details=False),
)

OCCLUDER_FAMILIES: tuple[TextureFamily, ...] = (
    TextureFamily("person", "person", (60, 60, 140), (40, 40, 40), 0.1, texel_m=0.01, details=False),
    TextureFamily("crate", "crate", (170, 130, 80), (110, 80, 45), 0.12, texel_m=0.01, details=False),
)

_BY_NAME = {f.name: f for f in FAMILIES + OCCLUDER_FAMILIES}


def get_family(name: str) -> TextureFamily:
    """Return the family called ``name``.

    Raises:
        KeyError: if there is no such family.
    """
    try:
        return _BY_NAME[name]
    except KeyError as exc:
        raise KeyError(f"unknown texture family {name!r}; known: {sorted(_BY_NAME)}") from exc


def _windows(img: F32, rng: np.random.Generator, fam: TextureFamily, texel: float, shutters: bool) -> None:
    """Draw storeys of windows with frames, sills, glass reflections and the odd lit or missing one."""
    h, w = img.shape[:2]
    floor_h = int(3.0 / texel)
    win_w, win_h = int(rng.uniform(1.0, 1.4) / texel), int(rng.uniform(1.2, 1.6) / texel)
    spacing = int(rng.uniform(2.4, 3.4) / texel)
    frame = max(2, int(0.06 / texel))
    first = int(rng.uniform(0.3, 1.0) * spacing)
    top = int(0.6 / texel)
    for f0 in range(top, h - int(1.0 / texel), floor_h):
        for x0 in range(first, w - win_w, spacing):
            if rng.random() < 0.08:
                continue
            x1, y1 = x0 + win_w, f0 + win_h
            if y1 >= h:
                continue
            cv2.rectangle(img, (x0 - frame, f0 - frame), (x1 + frame, y1 + frame), fam.accent, -1)
            lit = rng.random() < 0.12
            glass = np.array((230, 210, 140) if lit else (40, 55, 75), np.float32)
            grad = np.linspace(1.5, 0.7, win_h, dtype=np.float32)[:, None, None]
            img[f0:y1, x0:x1] = np.clip(glass * grad * (0.9 + 0.2 * rng.random()), 0, 255)
            if rng.random() < 0.3:  # curtain
                cw = int(win_w * rng.uniform(0.2, 0.5))
                img[f0:y1, x0 : x0 + cw] = _tint((190, 170, 150), rng, 0.2)
            mid_x, mid_y = (x0 + x1) // 2, f0 + win_h // 3
            cv2.line(img, (mid_x, f0), (mid_x, y1), fam.accent, frame)
            cv2.line(img, (x0, mid_y), (x1, mid_y), fam.accent, max(1, frame // 2))
            cv2.rectangle(
                img, (x0 - 2 * frame, y1 + frame), (x1 + 2 * frame, y1 + 3 * frame), (200, 200, 195), -1
            )
            if shutters:
                sw = win_w // 2
                colour = tuple(float(c) for c in _tint(fam.accent, rng, 0.1))
                cv2.rectangle(img, (x0 - frame - sw, f0), (x0 - frame, y1), colour, -1)
                cv2.rectangle(img, (x1 + frame, f0), (x1 + frame + sw, y1), colour, -1)
                for yy in range(f0, y1, max(3, frame * 2)):
                    cv2.line(img, (x0 - frame - sw, yy), (x0 - frame, yy), (40, 40, 40), 1)
                    cv2.line(img, (x1 + frame, yy), (x1 + frame + sw, yy), (40, 40, 40), 1)


def _brick(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = np.zeros((h, w, 3), np.float32)
    bw = max(4, int(fam.block_m / fam.texel_m))
    _blocks(img, rng, (bw, max(3, bw // 2)), (fam.base, fam.accent), 0.12)
    _modulate(img, rng, 48, 0.10)
    _windows(img, rng, fam, fam.texel_m, shutters=False)
    return img


def _plaster(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray(fam.base, np.float32)
    _modulate(img, rng, 64, 0.12)
    stains = np.clip(fractal_noise(rng, h, w, 96, octaves=3) - 0.8, 0, None)
    img *= (1.0 - 0.25 * stains)[..., None]
    plinth = int(0.6 / fam.texel_m)
    img[h - plinth :] *= 0.6
    for _ in range(int(rng.integers(3, 8))):  # cracks
        p = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        pts = [p.copy()]
        ang = rng.uniform(0, 2 * np.pi)
        for _ in range(int(rng.integers(6, 20))):
            ang += rng.normal(0, 0.6)
            p = p + 6 * np.array([np.cos(ang), np.sin(ang)])
            pts.append(p.copy())
        cv2.polylines(img, [np.asarray(pts, np.int32)], False, (70, 65, 60), 1)
    _windows(img, rng, fam, fam.texel_m, shutters=True)
    return img


def _concrete(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = np.zeros((h, w, 3), np.float32)
    bw = max(8, int(fam.block_m / fam.texel_m))
    _blocks(img, rng, (bw, bw // 2), (fam.base, fam.accent), 0.06)
    _modulate(img, rng, 32, 0.14)
    pores = rng.random((h, w)) < 0.01
    img[pores] *= 0.55
    return img


def _bare(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    """Return a bare rendered wall: faint mottling, joints every ``block_m`` and a darker coping."""
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray(fam.base, np.float32)
    _modulate(img, rng, 96, 0.04)
    joint = max(8, int(fam.block_m / fam.texel_m))
    for x in range(joint // 2, w, joint):
        cv2.line(img, (x, 0), (x, h), fam.accent, 1)
    coping = max(2, int(0.12 / fam.texel_m))
    img[:coping] = np.asarray(fam.accent, np.float32)
    return img


def _corrugated(rng: np.random.Generator, h: int, w: int, fam: TextureFamily, vertical: bool) -> F32:
    period = max(4, int(fam.block_m / fam.texel_m))
    coord = np.arange(w if vertical else h, dtype=np.float32)
    wave = 1.0 + 0.22 * np.sin(2 * np.pi * coord / period) + 0.15 * (coord % period < 2)
    shade = wave[None, :] if vertical else wave[:, None]
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray(fam.base, np.float32)
    img *= shade[..., None]
    _modulate(img, rng, 40, 0.08)
    rust = np.clip(fractal_noise(rng, h, w, 24) - 1.1, 0, 1)
    rust_col = np.array((120, 60, 30), np.float32)
    img += (rust[..., None] * 2.0).clip(0, 1) * (rust_col - img)
    return img


def _panel(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = _corrugated(rng, h, w, fam, vertical=True)
    rail = max(3, int(0.15 / fam.texel_m))
    img[:rail] = np.asarray(fam.accent, np.float32)
    img[h - rail :] = np.asarray(fam.accent, np.float32)
    for x in range(0, w, max(8, int(rng.uniform(2.0, 3.0) / fam.texel_m))):
        cv2.line(img, (x, 0), (x, h), fam.accent, 2)  # door seams / posts
    code = (
        "".join(rng.choice(list(string.ascii_uppercase), 4))
        + " "
        + "".join(rng.choice(list(string.digits), 6))
    )
    scale = h / 260.0
    _text(img, code, (int(w * rng.uniform(0.05, 0.5)), int(h * 0.22)), scale, (235, 235, 230))
    return img


def _shed(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = _corrugated(rng, h, w, fam, vertical=False)
    dw, dh = int(rng.uniform(2.8, 4.0) / fam.texel_m), int(rng.uniform(2.6, 3.4) / fam.texel_m)
    x0 = int(rng.uniform(0.1, 0.9) * max(1, w - dw))
    y0 = max(0, h - dh)
    slats = 0.8 + 0.25 * ((np.arange(dh) // 4) % 2)
    img[y0:h, x0 : x0 + dw] = np.asarray(fam.accent, np.float32) * slats[:, None, None]
    cv2.rectangle(img, (x0, y0), (x0 + dw, h - 1), (50, 50, 50), 3)
    return img


def _fence(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = np.empty((h, w, 3), np.float32)
    pw = max(4, int(fam.block_m / fam.texel_m))
    grain = fractal_noise(rng, h, w, 24, octaves=4, aspect=0.15)
    n = w // pw + 2
    plank = np.clip(np.asarray(fam.base, np.float32) * (1 + 0.15 * rng.standard_normal((n, 1))), 0, 255)
    xs = np.arange(w)
    img[:] = plank[xs // pw][None, :, :]
    img *= (1.0 + 0.12 * grain)[..., None]
    img[:, (xs % pw) < max(1, pw // 8)] = (30, 25, 20)
    tops = rng.integers(0, max(2, pw // 3), n)
    for i in range(n):  # ragged plank tops show the sky-coloured gap as dark
        img[: tops[i], i * pw : (i + 1) * pw] = (35, 30, 25)
    for frac in (0.2, 0.75):
        y = int(h * frac)
        cv2.rectangle(img, (0, y), (w, y + max(2, pw // 3)), fam.accent, -1)
    for x in range(int(rng.uniform(0, 60)), w, int(2.4 / fam.texel_m)):
        cv2.rectangle(img, (x, 0), (x + pw, h), fam.accent, -1)
    return img


def _foliage(
    rng: np.random.Generator, img: F32, fam: TextureFamily, density: float, mask: U8 | None = None
) -> None:
    """Scatter multi-scale leaf clusters over ``img``."""
    h, w = img.shape[:2]
    leaf = max(2, int(fam.block_m / fam.texel_m))
    for scale in (4.0, 2.0, 1.0):
        r = max(2, int(leaf * scale))
        count = int(density * h * w / (r * r * 4.0))
        xs = rng.integers(0, w, count)
        ys = rng.integers(0, h, count)
        shade = rng.uniform(0.55, 1.45, count) * (1.0 + 0.3 * (1.0 - ys / h))
        hue = rng.uniform(-0.15, 0.15, count)
        cols = np.asarray(fam.base, np.float64)[None, :] * shade[:, None]
        cols[:, 0] *= 1 + hue
        cols[:, 2] *= 1 - hue
        for x, y, c in zip(xs.tolist(), ys.tolist(), np.clip(cols, 0, 255).tolist(), strict=True):
            cv2.circle(img, (x, y), r, c, -1)
            if mask is not None:
                cv2.circle(mask, (x, y), r, 255, -1)
        dark = rng.random((h, w)) < 0.004 * density
        img[dark] = np.asarray(fam.accent, np.float32)


def _hedge(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray(fam.accent, np.float32)
    _foliage(rng, img, fam, 1.2)
    _modulate(img, rng, 40, 0.12)
    return img


def _treeline(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> tuple[F32, U8]:
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray((25, 45, 22), np.float32)
    mask = np.zeros((h, w), np.uint8)
    x = 0
    while x < w:  # tree crowns along the top
        r = int(rng.uniform(0.12, 0.28) * h)
        cy = int(rng.uniform(0.28, 0.5) * h)
        cv2.ellipse(mask, (x, cy), (r, int(r * 1.2)), 0, 0, 360, 255, -1)
        x += int(r * rng.uniform(0.8, 1.5))
    mask[int(0.55 * h) :] = 255
    trunk_w = max(2, int(0.3 / fam.texel_m))
    for tx in rng.integers(0, w, max(1, w // 40)):
        cv2.rectangle(img, (int(tx), int(0.45 * h)), (int(tx) + trunk_w, h), fam.accent, -1)
    _foliage(rng, img, fam, 0.8)
    _modulate(img, rng, 32, 0.15)
    return img, mask


def _person(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> tuple[F32, U8]:
    img = np.zeros((h, w, 3), np.float32)
    mask = np.zeros((h, w), np.uint8)
    shirt = tuple(float(c) for c in rng.uniform(30, 230, 3))
    trousers = tuple(float(c) for c in rng.uniform(20, 120, 3))
    skin = tuple(float(c) for c in np.array((200, 160, 130)) * rng.uniform(0.5, 1.1))
    cx = w // 2
    head = h // 16
    parts = [
        ("ellipse", (cx, head + 2), (head, int(head * 1.2)), skin),
        ("rect", (cx - w // 4, 2 * head + 2), (cx + w // 4, int(h * 0.55)), shirt),
        ("rect", (cx - w // 4 - w // 10, 2 * head + 6), (cx - w // 4, int(h * 0.5)), shirt),
        ("rect", (cx + w // 4, 2 * head + 6), (cx + w // 4 + w // 10, int(h * 0.5)), shirt),
        ("rect", (cx - w // 4, int(h * 0.55)), (cx - 2, h - 1), trousers),
        ("rect", (cx + 2, int(h * 0.55)), (cx + w // 4, h - 1), trousers),
    ]
    for kind, a, b, colour in parts:
        if kind == "ellipse":
            cv2.ellipse(img, a, b, 0, 0, 360, colour, -1)
            cv2.ellipse(mask, a, b, 0, 0, 360, 255, -1)
        else:
            cv2.rectangle(img, a, b, colour, -1)
            cv2.rectangle(mask, a, b, 255, -1)
    _modulate(img, rng, 8, 0.15)
    return img, mask


def _crate(rng: np.random.Generator, h: int, w: int, fam: TextureFamily) -> F32:
    img = _fence(rng, h, w, fam)
    t = max(3, w // 12)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), fam.accent, t)
    cv2.line(img, (0, 0), (w - 1, h - 1), fam.accent, t)
    return img


def _add_details(rng: np.random.Generator, img: F32, fam: TextureFamily) -> None:
    """Paint 2-4 unique details: signs with text, doors, posters, paint patches."""
    h, w = img.shape[:2]
    px = 1.0 / fam.texel_m
    for _ in range(int(rng.integers(2, 5))):
        kind = rng.choice(["sign", "door", "poster", "patch"])
        colour: tuple[float, ...] = tuple(float(c) for c in rng.uniform(20, 250, 3))
        if kind == "door" and h > 2.4 * px:
            dw, dh = int(1.0 * px), int(2.1 * px)
            x0 = int(rng.uniform(0, max(1, w - dw)))
            cv2.rectangle(img, (x0, h - dh), (x0 + dw, h - 1), colour, -1)
            cv2.rectangle(img, (x0, h - dh), (x0 + dw, h - 1), (30, 30, 30), max(1, int(0.05 * px)))
            cv2.circle(img, (x0 + int(0.85 * dw), h - dh // 2), max(1, int(0.04 * px)), (220, 210, 120), -1)
        elif kind in ("sign", "poster"):
            sw = int(rng.uniform(0.6, 1.6) * px)
            sh = int(sw * rng.uniform(0.3, 0.8)) if kind == "sign" else int(sw * 1.4)
            x0 = int(rng.uniform(0, max(1, w - sw)))
            y0 = int(rng.uniform(0.1, 0.8) * max(1, h - sh))
            cv2.rectangle(img, (x0, y0), (x0 + sw, y0 + sh), colour, -1)
            ink = (250.0, 250.0, 250.0) if sum(colour) < 380 else (15.0, 15.0, 15.0)
            cv2.rectangle(img, (x0, y0), (x0 + sw, y0 + sh), ink, max(1, sw // 30))
            for line in range(2 if kind == "sign" else 4):
                word = "".join(
                    rng.choice(list(string.ascii_uppercase + string.digits), int(rng.integers(3, 7)))
                )
                scale = sw / 160.0
                org = (x0 + sw // 12, y0 + int((line + 1) * sh / (3 if kind == "sign" else 5)))
                _text(img, word, org, scale, ink)
            if kind == "poster":
                cv2.circle(img, (x0 + sw // 2, y0 + int(sh * 0.8)), sw // 6, ink, -1)
        else:
            center = (int(rng.uniform(0, w)), int(rng.uniform(0.3, 1.0) * h))
            axes = (int(rng.uniform(0.3, 1.2) * px), int(rng.uniform(0.2, 0.8) * px))
            cv2.ellipse(img, center, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)


_GENERATORS: dict[str, Callable[..., F32 | tuple[F32, U8]]] = {
    "brick": _brick,
    "plaster": _plaster,
    "concrete": _concrete,
    "bare": _bare,
    "panel": _panel,
    "shed": _shed,
    "fence": _fence,
    "hedge": _hedge,
    "treeline": _treeline,
    "person": _person,
    "crate": _crate,
}


def texture_size_px(family: TextureFamily, size_m: float, max_px: int = 1024) -> int:
    """Return the texture side in texels for ``size_m`` metres of ``family``."""
    return int(np.clip(round(size_m / family.texel_m), 8, max_px))


def make_texture(family: TextureFamily, seed: int, width_m: float, height_m: float) -> U8:
    """Return the RGBA texture of one placement of ``family`` covering ``width_m x height_m``.

    The same ``(family, seed, size)`` always gives the same texture.
    """
    w = texture_size_px(family, width_m)
    h = texture_size_px(family, height_m)
    name_key = sum((i + 1) * ord(c) for i, c in enumerate(family.name))
    rng = np.random.default_rng([seed & 0xFFFFFFFF, name_key])
    out = _GENERATORS[family.kind](rng, h, w, family)
    if isinstance(out, tuple):
        rgb, alpha = out
    else:
        rgb, alpha = out, np.full((h, w), 255, np.uint8)
    if family.details:
        _add_details(rng, rgb, family)
    tex = np.empty((h, w, 4), np.uint8)
    tex[..., :3] = np.clip(rgb, 0, 255)
    tex[..., 3] = alpha
    return tex
