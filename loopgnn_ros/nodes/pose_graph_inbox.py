"""The pose graph node's inbox: keyframes and loop closures waiting for the graph, drained in batches."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Batch", "Inbox"]


@dataclass
class Batch:
    """What one drain of the inbox hands the graph: every queued keyframe, then every queued loop."""

    keyframes: list[Any] = field(default_factory=list)
    loops: list[Any] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.keyframes or self.loops)


class Inbox:
    """Thread-safe queue between the subscription callbacks and the graph's worker thread.

    Keyframes are never dropped (the odometry chain needs every one); loop closures are bounded by
    ``max_loops``: when full, the oldest is dropped and counted, so the graph is never more than
    ``max_loops`` closures behind the detector (those of the batch in work included).
    """

    def __init__(self, max_loops: int) -> None:
        if max_loops < 1:
            raise ValueError(f"max_loops must be >= 1, got {max_loops}")
        self.max_loops = int(max_loops)
        self.dropped_loops = 0
        self.peak_loops = 0
        self._keyframes: deque[Any] = deque()
        self._loops: deque[Any] = deque()
        self._in_work = 0
        self._cond = threading.Condition()
        self._closed = False

    def put_keyframe(self, msg: Any) -> None:
        """Queue a keyframe message."""
        with self._cond:
            self._keyframes.append(msg)
            self._cond.notify()

    def put_loop(self, msg: Any) -> bool:
        """Queue a loop closure message; return False if a closure was dropped for it.

        The closures queued plus those of the batch in work never exceed ``max_loops``: when full, the
        oldest queued closure is dropped (or this one, while the whole allowance is in work).
        """
        with self._cond:
            full = len(self._loops) + self._in_work >= self.max_loops
            if full:
                self.dropped_loops += 1
                if not self._loops:
                    return False
                self._loops.popleft()
            self._loops.append(msg)
            self.peak_loops = max(self.peak_loops, len(self._loops) + self._in_work)
            self._cond.notify()
            return not full

    def take(self, timeout: float) -> Batch:
        """Return everything queued (waiting up to ``timeout`` s for something); mark it in work."""
        with self._cond:
            if not self._keyframes and not self._loops and not self._closed:
                self._cond.wait(timeout)
            batch = Batch(list(self._keyframes), list(self._loops))
            self._keyframes.clear()
            self._loops.clear()
            self._in_work = len(batch.loops)
            return batch

    def done(self) -> None:
        """Mark the batch handed out by :meth:`take` as in the graph."""
        with self._cond:
            self._in_work = 0

    def close(self) -> None:
        """Wake the worker; later takes return what is left, without waiting."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def queued_loops(self) -> int:
        """Return the loop closures received but not yet in the graph (queued or in the current batch)."""
        with self._cond:
            return len(self._loops) + self._in_work

    @property
    def queued_keyframes(self) -> int:
        """Return the keyframes received but not yet taken by the worker."""
        with self._cond:
            return len(self._keyframes)
