"""Streaming approximate-time pairing of stamped messages (like message_filters' ApproximateTime).

One stream is the *pivot* (the camera): every pivot message is matched with the message of each
other stream whose stamp is nearest to it, provided it lies within ``slop_ns``. A pivot is decided
as soon as every other stream has delivered a message stamped at or after it (nothing later can
be nearer), or once it is older than ``max_age_ns`` relative to the newest stamp seen, or when its
queue overflows, or on `ApproximateTimePairer.flush`. Secondary messages may serve several pivots
(an odometry message between two images can be the nearest to both). Every stream keeps a bounded
queue; what cannot be matched is counted in `PairerStats`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

__all__ = ["ApproximateTimePairer", "Match", "PairerStats"]

T = TypeVar("T")


@dataclass(frozen=True)
class Match(Generic[T]):
    """A pivot message and its nearest partner on every other stream."""

    stamp_ns: int
    items: dict[str, T]
    stamps: dict[str, int]

    def offset_ns(self, stream: str) -> int:
        """Return the partner's stamp minus the pivot's stamp on ``stream``."""
        return self.stamps[stream] - self.stamp_ns


@dataclass
class PairerStats:
    """Counters of a pairer.

    Attributes:
        matched: pivots emitted with a partner on every stream.
        unmatched: pivots dropped because a stream had nothing within the slop.
        overflow: per stream, messages pushed out of a full queue before being decided.
        out_of_order: per stream, messages rejected because their stamp went backwards.
    """

    matched: int = 0
    unmatched: int = 0
    overflow: dict[str, int] = field(default_factory=dict)
    out_of_order: dict[str, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        """Return the number of pivots and messages that were lost, all causes together."""
        return self.unmatched + sum(self.overflow.values()) + sum(self.out_of_order.values())


class ApproximateTimePairer(Generic[T]):
    """Pair a pivot stream with other streams by nearest stamp within a slop.

    Args:
        streams: stream names; the first is the pivot unless ``pivot`` is given.
        slop_ns: largest accepted ``|stamp_other - stamp_pivot|``.
        queue_size: messages kept per stream (pending pivots, or candidates on other streams).
        max_age_ns: decide a pivot once the newest stamp seen on any stream is this much newer,
            even if a stream has not caught up, provided that stream has also been silent that long
            (no message arrived for ``max_age_ns`` by the arrival times given to `push`): a silent stream
            must not stall the output, a stream that is only late (a busy executor serving it behind
            the others) must not lose its partners. None waits for the queue to overflow or `flush`.
        pivot: name of the pivot stream.
    """

    def __init__(
        self,
        streams: Sequence[str],
        *,
        slop_ns: int,
        queue_size: int = 100,
        max_age_ns: int | None = None,
        pivot: str | None = None,
    ) -> None:
        names = list(streams)
        if len(names) < 2 or len(set(names)) != len(names):
            raise ValueError(f"need at least two distinct stream names, got {names}")
        if pivot is not None and pivot not in names:
            raise ValueError(f"pivot {pivot!r} is not one of the streams {names}")
        if slop_ns < 0 or queue_size < 1 or (max_age_ns is not None and max_age_ns < 0):
            raise ValueError("slop_ns and max_age_ns must be >= 0 and queue_size >= 1")
        self.pivot = pivot if pivot is not None else names[0]
        self.others = [n for n in names if n != self.pivot]
        self.slop_ns = int(slop_ns)
        self.queue_size = int(queue_size)
        self.max_age_ns = None if max_age_ns is None else int(max_age_ns)
        self.stats = PairerStats(overflow=dict.fromkeys(names, 0), out_of_order=dict.fromkeys(names, 0))
        self._queues: dict[str, deque[tuple[int, T]]] = {n: deque() for n in names}
        self._last: dict[str, int | None] = dict.fromkeys(names)
        self._newest: int | None = None
        self._arrived: dict[str, int | None] = dict.fromkeys(names)
        self._first: int | None = None
        self._now: int | None = None

    @property
    def streams(self) -> list[str]:
        """Return all stream names, pivot first."""
        return [self.pivot, *self.others]

    def pending(self, stream: str) -> int:
        """Return how many messages of ``stream`` are queued."""
        return len(self._queues[stream])

    def push(self, stream: str, stamp_ns: int, item: T, arrival_ns: int | None = None) -> list[Match[T]]:
        """Add a message and return the matches it completes, oldest first.

        ``arrival_ns`` is when the message arrived (a monotonic clock; None = its stamp, as when reading a
        bag in stamp order): a stream counts as silent when nothing arrived on it for ``max_age_ns``.

        Raises:
            KeyError: if ``stream`` is not one of the pairer's streams.
        """
        if stream not in self._queues:
            raise KeyError(f"unknown stream {stream!r}; streams are {self.streams}")
        stamp = int(stamp_ns)
        arrival = stamp if arrival_ns is None else int(arrival_ns)
        self._first = arrival if self._first is None else self._first
        self._now = arrival if self._now is None else max(self._now, arrival)
        self._arrived[stream] = arrival
        last = self._last[stream]
        if last is not None and stamp <= last:
            self.stats.out_of_order[stream] += 1
            return []
        self._last[stream] = stamp
        self._newest = stamp if self._newest is None else max(self._newest, stamp)
        queue = self._queues[stream]
        queue.append((stamp, item))
        out: list[Match[T]] = []
        if stream == self.pivot:
            while len(queue) > self.queue_size:
                out.extend(self._decide_oldest())
        else:
            while len(queue) > self.queue_size:
                queue.popleft()
                self.stats.overflow[stream] += 1
        out.extend(self._drain(final=False))
        return out

    def reset(self) -> None:
        """Drop every queued message and forget the last stamps (the clock jumped back); keep the counters."""
        for queue in self._queues.values():
            queue.clear()
        self._last = dict.fromkeys(self._queues)
        self._newest = None
        self._arrived = dict.fromkeys(self._queues)
        self._first = None
        self._now = None

    def push_many(self, messages: Iterable[tuple[str, int, T]]) -> list[Match[T]]:
        """Push ``(stream, stamp_ns, item)`` messages in order and return all completed matches."""
        out: list[Match[T]] = []
        for stream, stamp, item in messages:
            out.extend(self.push(stream, stamp, item))
        return out

    def flush(self) -> list[Match[T]]:
        """Decide every pending pivot with the messages available (end of input)."""
        return self._drain(final=True)

    def _ready(self, stamp: int) -> bool:
        """Return whether the pivot stamped ``stamp`` can be decided.

        Every other stream caught up with it, or it is ``max_age_ns`` old and every stream that did not
        catch up has been silent as long.
        """
        aged = (
            self.max_age_ns is not None
            and self._newest is not None
            and self._newest - stamp > self.max_age_ns
        )
        for name in self.others:
            last = self._last[name]
            if last is not None and last >= stamp:
                continue
            if not (aged and self._silent(name)):
                return False
        return True

    def _silent(self, name: str) -> bool:
        """Return whether nothing arrived on ``name`` for ``max_age_ns`` (never = since the first message)."""
        if self.max_age_ns is None or self._now is None or self._first is None:
            return False
        arrived = self._arrived[name]
        return self._now - (self._first if arrived is None else arrived) > self.max_age_ns

    def _drain(self, *, final: bool) -> list[Match[T]]:
        out: list[Match[T]] = []
        pivots = self._queues[self.pivot]
        while pivots and (final or self._ready(pivots[0][0])):
            out.extend(self._decide_oldest())
        return out

    def _decide_oldest(self) -> list[Match[T]]:
        stamp, item = self._queues[self.pivot].popleft()
        items: dict[str, T] = {self.pivot: item}
        stamps: dict[str, int] = {self.pivot: stamp}
        complete = True
        for name in self.others:
            best = self._nearest(name, stamp)
            if best is None:
                complete = False
            else:
                stamps[name], items[name] = best
        if not complete:
            self.stats.unmatched += 1
            return []
        self.stats.matched += 1
        return [Match(stamp_ns=stamp, items=items, stamps=stamps)]

    def _nearest(self, name: str, stamp: int) -> tuple[int, T] | None:
        """Return the queued message of ``name`` nearest ``stamp`` within the slop; prune older ones."""
        queue = self._queues[name]
        best_index = -1
        best_gap = self.slop_ns + 1
        for index, (other, _) in enumerate(queue):
            gap = abs(other - stamp)
            if gap < best_gap:
                best_index, best_gap = index, gap
            if other >= stamp:
                break
        # Later pivots are newer, so their nearest partner is never before this one's.
        keep_from = best_index if best_index >= 0 else self._first_at_or_after(queue, stamp - self.slop_ns)
        for _ in range(keep_from):
            queue.popleft()
        if best_index < 0:
            return None
        return queue[0]

    @staticmethod
    def _first_at_or_after(queue: deque[tuple[int, T]], stamp: int) -> int:
        for index, (other, _) in enumerate(queue):
            if other >= stamp:
                return index
        return len(queue)
