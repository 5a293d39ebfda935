"""The dark circular border of a fisheye-like lens: find it in a folder's frames, fill it from each frame.

A lens whose image circle is smaller than the sensor leaves a dark ring (and often a bright lens edge) at
the same pixels of every frame. Local features there match between any two frames at the same positions,
which fits any epipolar geometry: RANSAC then accepts false pairs, and VLAD spends its words on the ring.

`detect_lens_circle` finds the circle from the frames' content alone: the mean grey image of a sample of
frames is split by Otsu's threshold, a circle is fitted (robust least squares) to the lit region's boundary
away from the image border, and it is accepted only as a sharp, dark, round border: small fit residual,
at least 5 % of the image outside it, the outside at most half as bright as the inside, and the edge's
start (the radius kept: the last one-pixel ring, inward from the circle, still 90 % of the way from the dark
outside to the plateau just inside the edge) at least 3/4 of the radius. An ordinary lens's vignetting is
neither dark nor round enough (the test's 40 % falloff leaves the outside at 0.7 of the inside).
`fill_outside` replaces the pixels outside the kept radius by a smooth continuation of the frame's own
content (normalised Gaussian convolution), so no edge and nothing static is left there. Filling black would
leave the disk's edge, itself a static structure.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["MAX_SAMPLES", "LensCircle", "detect_lens_circle", "fill_outside"]

_LOG = logging.getLogger(__name__)

#: frames averaged to find the circle (evenly spaced over the folder)
MAX_SAMPLES = 32
_MIN_BOUNDARY_POINTS = 24
_MIN_OUTSIDE_FRACTION = 0.05
_MAX_OUTSIDE_BRIGHTNESS = 0.5  # outside level / inside level
_EDGE_LEVEL = 0.9  # the radius kept is where the mean profile is still 90 % of the way up to the inside level
_MIN_KEEP_RATIO = 0.75  # keep radius / radius: a sharp border, not a gradual vignetting
_FILL_SIGMA = 1.0 / 8.0  # of the long side


@dataclass(frozen=True)
class LensCircle:
    """The image circle of a lens with a dark border, in the raw frames' pixels.

    Attributes:
        cx, cy: centre.
        radius: the circle fitted to the border (the middle of the bright-to-dark edge).
        keep_radius: pixels within this radius are the image; the rest is filled.
        width, height: size of the frames it was found in.
    """

    cx: float
    cy: float
    radius: float
    keep_radius: float
    width: int
    height: int

    def mask(self) -> npt.NDArray[np.bool_]:
        """Return the ``height x width`` mask of the pixels kept (within ``keep_radius``)."""
        return _radii(self.width, self.height, self.cx, self.cy) <= self.keep_radius

    def kept_fraction(self) -> float:
        """Return the fraction of the frame's pixels kept."""
        return float(self.mask().mean())


def _radii(width: int, height: int, cx: float, cy: float) -> npt.NDArray[np.float64]:
    yy, xx = np.mgrid[:height, :width]
    return np.asarray(np.hypot(xx - cx, yy - cy), dtype=np.float64)


def _gray(image: np.ndarray) -> npt.NDArray[np.float32]:
    arr = np.asarray(image)
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr[:, :, :3], cv2.COLOR_RGB2GRAY)
    return np.asarray(arr, dtype=np.float32)


def _fit_circle(points: np.ndarray) -> tuple[float, float, float]:
    """Return the least-squares circle ``(cx, cy, r)`` through ``points`` (algebraic fit)."""
    x, y = points[:, 0].astype(np.float64), points[:, 1].astype(np.float64)
    design = np.stack([2.0 * x, 2.0 * y, np.ones_like(x)], axis=1)
    (cx, cy, c), *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    return float(cx), float(cy), float(np.sqrt(max(c + cx * cx + cy * cy, 0.0)))


def _border_points(mean: np.ndarray) -> npt.NDArray[np.int64] | None:
    """Return the boundary of the largest lit region (Otsu) away from the image border, or None."""
    gray8 = np.clip(mean, 0, 255).astype(np.uint8)
    _, lit = cv2.threshold(gray8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(lit)
    if count < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = np.asarray(labels == largest, dtype=np.uint8)
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    points = np.asarray(max(contours, key=len)).reshape(-1, 2).astype(np.int64)
    h, w = mean.shape
    inner = (points[:, 0] > 1) & (points[:, 0] < w - 2) & (points[:, 1] > 1) & (points[:, 1] < h - 2)
    return points[inner]


def _robust_circle(points: np.ndarray) -> tuple[float, float, float, float] | None:
    """Return ``(cx, cy, r, median residual)`` after dropping boundary points far off the circle."""
    for _ in range(4):
        if len(points) < _MIN_BOUNDARY_POINTS:
            return None
        cx, cy, r = _fit_circle(points)
        residual = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r)
        keep = residual <= max(2.0 * float(np.median(residual)), 1.0)
        if keep.all():
            return cx, cy, r, float(np.median(residual))
        points = points[keep]
    cx, cy, r = _fit_circle(points)
    residual = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r)
    return cx, cy, r, float(np.median(residual))


def _profile(mean: np.ndarray, radii: np.ndarray, r: float) -> dict[int, float]:
    """Return the mean grey level of each one-pixel ring ``k`` (radii ``[k - 0.5, k + 0.5)``) up to ``r``."""
    rings = np.rint(radii).astype(np.int64)
    inside = rings <= int(np.floor(r))
    sums = np.bincount(rings[inside], weights=mean[inside])
    counts = np.bincount(rings[inside])
    return {k: float(sums[k] / counts[k]) for k in range(len(counts)) if counts[k]}


def _keep_radius(mean: np.ndarray, radii: np.ndarray, r: float, outside: float) -> float:
    """Return where the edge starts: the outer radius of the last ring, inward from ``r``, at the 90 % level.

    The level is 90 % of the way from the dark ``outside`` to the plateau just inside the edge (the median
    ring level over ``[0.7 r, 0.9 r]``).
    """
    profile = _profile(mean, radii, r)
    plateau = [v for k, v in profile.items() if 0.7 * r <= k <= 0.9 * r]
    if not plateau:
        return 0.0
    level = outside + _EDGE_LEVEL * (float(np.median(plateau)) - outside)
    for k in sorted(profile, reverse=True):
        if profile[k] >= level:
            return k + 0.5
    return 0.0


def detect_lens_circle(frames: Sequence[np.ndarray]) -> LensCircle | None:
    """Return the dark round border the frames of one camera share, or None if they show none.

    Args:
        frames: raw RGB (or mono) frames of one camera, all of one size; a few dozen are enough.
    """
    if not frames or len({np.shape(f)[:2] for f in frames}) != 1:
        return None
    mean = np.mean([_gray(f) for f in frames], axis=0)
    h, w = mean.shape
    points = _border_points(mean)
    fit = None if points is None else _robust_circle(points)
    if fit is None:
        return None
    cx, cy, r, residual = fit
    if not (0 <= cx < w and 0 <= cy < h) or r < 0.25 * min(w, h) or residual > max(1.0, 0.01 * r):
        return None
    radii = _radii(w, h, cx, cy)
    outside_px = radii > r
    if outside_px.mean() < _MIN_OUTSIDE_FRACTION:
        return None
    inside = float(np.median(mean[radii <= 0.8 * r]))
    outside = float(np.median(mean[outside_px]))
    if outside > _MAX_OUTSIDE_BRIGHTNESS * inside:
        return None
    keep = _keep_radius(mean, radii, r, outside)
    if keep < _MIN_KEEP_RATIO * r:
        return None
    return LensCircle(cx, cy, r, keep, w, h)


def fill_outside(image: np.ndarray, circle: LensCircle) -> npt.NDArray[np.uint8]:
    """Return ``image`` with the pixels outside the kept circle filled from its own content.

    A frame of another size than the circle's is returned unchanged.
    """
    arr = np.asarray(image)
    if arr.shape[:2] != (circle.height, circle.width):
        return np.asarray(arr, dtype=np.uint8)
    keep = circle.mask()
    weight = keep.astype(np.float32)
    sigma = _FILL_SIGMA * max(circle.width, circle.height)
    values = arr.astype(np.float32)
    if values.ndim == 2:
        values = values[:, :, None]
    blurred = cv2.GaussianBlur(values * weight[:, :, None], (0, 0), sigma).reshape(values.shape)
    norm = cv2.GaussianBlur(weight, (0, 0), sigma)[:, :, None]
    mean_colour = values[keep].mean(axis=0) if keep.any() else values.reshape(-1, values.shape[2]).mean(0)
    fill = np.where(norm > 1e-4, blurred / np.maximum(norm, 1e-4), mean_colour)
    out = values.copy()
    out[~keep] = fill[~keep]
    filled: npt.NDArray[np.uint8] = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return filled.reshape(arr.shape)
