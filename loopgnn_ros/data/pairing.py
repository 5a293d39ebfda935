"""Timestamp pairing for recorded data: the streaming pairer of `loopgnn_ros.core.sync` plus array helpers."""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.sync import ApproximateTimePairer, Match, PairerStats

__all__ = ["ApproximateTimePairer", "Match", "PairerStats", "nearest_indices", "pair_stream"]


def nearest_indices(
    pivot_ns: npt.ArrayLike, other_ns: npt.ArrayLike, tolerance_ns: int
) -> npt.NDArray[np.int64]:
    """Return, for each pivot stamp, the index of the nearest ``other`` stamp, or -1 beyond the tolerance.

    Both arrays must be sorted ascending (ties go to the earlier stamp), as `ApproximateTimePairer` does.
    """
    pivot = np.asarray(pivot_ns, dtype=np.int64).reshape(-1)
    other = np.asarray(other_ns, dtype=np.int64).reshape(-1)
    if other.size == 0:
        return np.full(pivot.shape, -1, dtype=np.int64)
    if np.any(np.diff(other) < 0):
        raise ValueError("other stamps must be sorted ascending")
    right = np.clip(np.searchsorted(other, pivot, side="left"), 0, other.size - 1)
    left = np.clip(right - 1, 0, other.size - 1)
    gap_left = np.abs(pivot - other[left])
    gap_right = np.abs(other[right] - pivot)
    best = np.where(gap_left <= gap_right, left, right)
    gap = np.minimum(gap_left, gap_right)
    return np.where(gap <= tolerance_ns, best, -1).astype(np.int64)


def pair_stream(
    messages: Iterable[tuple[str, int, object]],
    streams: list[str],
    *,
    tolerance_ns: int,
    queue_size: int = 1000,
    stats: PairerStats | None = None,
) -> Iterator[Match[object]]:
    """Pair a time-ordered ``(stream, stamp_ns, item)`` iterable; the first of ``streams`` is the pivot.

    Messages of streams not listed are ignored. When ``stats`` is given it receives the final counters.
    """
    pairer: ApproximateTimePairer[object] = ApproximateTimePairer(
        streams, slop_ns=tolerance_ns, queue_size=queue_size
    )
    wanted = set(streams)
    for stream, stamp, item in messages:
        if stream in wanted:
            yield from pairer.push(stream, stamp, item)
    yield from pairer.flush()
    if stats is not None:
        stats.matched = pairer.stats.matched
        stats.unmatched = pairer.stats.unmatched
        stats.overflow = dict(pairer.stats.overflow)
        stats.out_of_order = dict(pairer.stats.out_of_order)
