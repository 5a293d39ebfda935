"""Cumulative-distance keyframe selection: a new keyframe every ``distance_m`` of travelled path."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["KeyframeSelector", "select_keyframes"]


class KeyframeSelector:
    """Pick keyframes from a stream of odometry poses by accumulated path length.

    The first pose offered is a keyframe. After that, the Euclidean lengths of the steps between
    consecutive poses are summed, and a pose becomes a keyframe as soon as the sum since the last
    keyframe reaches ``distance_m``; the sum then restarts from zero.
    """

    def __init__(self, distance_m: float = 0.5) -> None:
        if not np.isfinite(distance_m) or distance_m <= 0.0:
            raise ValueError(f"keyframe distance must be a positive number of metres, got {distance_m}")
        self.distance_m = float(distance_m)
        self._last_stamp: int | None = None
        self._last_position: npt.NDArray[np.float64] | None = None
        self._accumulated = 0.0
        self.count = 0

    def reset(self) -> None:
        """Forget all history: the next pose offered is a keyframe again."""
        self._last_stamp = None
        self._last_position = None
        self._accumulated = 0.0
        self.count = 0

    def offer(self, stamp_ns: int, pose: npt.ArrayLike) -> bool:
        """Offer the pose at ``stamp_ns`` and return True if it is a new keyframe.

        Raises:
            ValueError: if the pose is not a finite 4x4 matrix or the stamp does not increase.
        """
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (4, 4) or not np.all(np.isfinite(p)):
            raise ValueError(f"keyframe selector needs a finite 4x4 pose, got shape {p.shape} at {stamp_ns}")
        stamp = int(stamp_ns)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            raise ValueError(
                f"stamps must increase strictly: got {stamp} after {self._last_stamp}; "
                "sort the poses by time or reset() the selector"
            )
        position = p[:3, 3].copy()
        self._last_stamp = stamp
        if self._last_position is None:
            self._last_position = position
            self.count += 1
            return True
        self._accumulated += float(np.linalg.norm(position - self._last_position))
        self._last_position = position
        if self._accumulated >= self.distance_m:
            self._accumulated = 0.0
            self.count += 1
            return True
        return False


def select_keyframes(
    stamps_ns: Sequence[int] | npt.NDArray[np.int64],
    poses: Sequence[npt.ArrayLike] | npt.NDArray[np.float64],
    distance_m: float = 0.5,
) -> npt.NDArray[np.int64]:
    """Return the indices of the keyframes in a time-ordered pose sequence (see `KeyframeSelector`)."""
    if len(stamps_ns) != len(poses):
        raise ValueError(f"{len(stamps_ns)} stamps for {len(poses)} poses: they must pair up")
    selector = KeyframeSelector(distance_m)
    chosen = [
        i for i, (stamp, pose) in enumerate(zip(stamps_ns, poses, strict=True)) if selector.offer(stamp, pose)
    ]
    return np.asarray(chosen, dtype=np.int64)
