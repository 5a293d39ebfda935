"""Frames of a synthetic fisheye-like camera: changing content inside a circle, a static dark rim outside."""

from __future__ import annotations

import cv2
import numpy as np

#: the image circle of `fisheye_frames` at 160 x 120 (cut by the top and bottom edges, as a real one)
CENTRE = (74.0, 58.0)
RADIUS = 64.0


def texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Return a random RGB texture of discs and boxes on grey (a different one for every call)."""
    img = np.full((height, width, 3), 140, np.uint8)
    for _ in range(width // 2):
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        colour = tuple(int(c) for c in rng.integers(60, 256, 3))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(2, 8)), colour, -1)
        else:
            corner = (x + int(rng.integers(3, 12)), y + int(rng.integers(3, 12)))
            cv2.rectangle(img, (x, y), corner, colour, -1)
    return img


def with_rim(content: np.ndarray, centre: tuple[float, float] = CENTRE, radius: float = RADIUS) -> np.ndarray:
    """Return ``content`` seen through a lens: dark outside the circle, a bright lens edge, a little blur."""
    h, w = content.shape[:2]
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot(xx - centre[0], yy - centre[1])
    out = content.astype(np.float32)
    out[r > radius] = 12.0
    out[(r > radius + 2) & (r <= radius + 3)] = 90.0  # the lens edge: bright, static
    out = cv2.GaussianBlur(out, (0, 0), 0.8)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def fisheye_frames(n: int, seed: int = 0, height: int = 120, width: int = 160) -> list[np.ndarray]:
    """Return ``n`` frames with new content each behind the same lens rim."""
    rng = np.random.default_rng(seed)
    return [with_rim(texture(rng, height, width)) for _ in range(n)]
