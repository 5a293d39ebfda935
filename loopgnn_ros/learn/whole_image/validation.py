"""Validation of a whole-image model: how often a keyframe's nearest descriptor is the same place."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["place_recall_at_1"]


def place_recall_at_1(
    descriptors: npt.NDArray[np.float32],
    positions: npt.NDArray[np.float64],
    *,
    radius_m: float = 10.0,
    exclude: int = 30,
) -> float:
    """Return the fraction of revisiting keyframes whose most similar keyframe is within ``radius_m``.

    Only keyframes more than ``exclude`` apart in the sequence count (the recent window); a query counts
    when some such keyframe lies within ``radius_m`` of it. NaN when no query has a revisit.
    """
    n = len(descriptors)
    if n == 0 or not np.isfinite(positions).all():
        return float("nan")
    sim = descriptors @ descriptors.T
    dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)
    far = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :]) > exclude
    revisit = (far & (dist <= radius_m)).any(axis=1)
    if not revisit.any():
        return float("nan")
    sim = np.where(far, sim, -np.inf)
    best = sim.argmax(axis=1)
    hits = dist[np.arange(n), best] <= radius_m
    return float(hits[revisit].mean())
