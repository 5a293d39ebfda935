"""A textured cylindrical panorama: camera images of a circular drive for node tests (no renderer needed)."""

from __future__ import annotations

import cv2
import numpy as np

from loopgnn_ros.core.geometry import make_pose

WIDTH = 4096
HEIGHT = 512
CROP = 512


def panorama(seed: int = 0) -> np.ndarray:
    """Return a ``HEIGHT x WIDTH`` RGB texture of random shapes (corner-rich, non-repetitive)."""
    rng = np.random.default_rng(seed)
    img = (rng.random((HEIGHT // 8, WIDTH // 8, 3)) * 255).astype(np.uint8)
    img = cv2.resize(img, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    for _ in range(1500):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, WIDTH)), int(rng.integers(0, HEIGHT))
        size = int(rng.integers(6, 40))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + size, y + int(rng.integers(6, 40))), color, -1)
        else:
            cv2.circle(img, (x, y), size // 2, color, -1)
    return img


def view(pano: np.ndarray, column: float) -> np.ndarray:
    """Return the ``CROP x CROP`` view starting at ``column`` (wrapping around the panorama)."""
    start = round(column) % WIDTH
    cols = (np.arange(CROP) + start) % WIDTH
    return np.ascontiguousarray(pano[:, cols])


def circle_pose(step: int, steps_per_lap: int, radius: float) -> np.ndarray:
    """Return the body pose after ``step`` steps on a circle (heading along the tangent)."""
    a = 2 * np.pi * step / steps_per_lap
    yaw = a + np.pi / 2
    return make_pose([radius * np.cos(a), radius * np.sin(a), 0.0], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
