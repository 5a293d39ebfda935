"""Two-stage pipeline: prepare item k+1 (feature extraction) while item k is finished (scoring, verification).

The detector node feeds it from its drop-oldest work queue. Each stage is one thread, so items leave in the
order they came; between the stages a bounded hand-off blocks the first stage when the second is behind, so
a backlog builds up only in the source queue, where its overload policy (drop the oldest) applies.
With ``pipelined=False`` one thread runs both stages back to back (the sequential detector).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from functools import partial
from typing import Generic, Protocol, TypeVar

__all__ = ["Handoff", "Pipeline", "Source"]

W = TypeVar("W")
P = TypeVar("P")
T = TypeVar("T")
W_co = TypeVar("W_co", covariant=True)

_POLL_S = 0.1


class Source(Protocol[W_co]):
    """Where the pipeline takes its work from (e.g. :class:`loopgnn_ros.nodes.work_queue.DropOldestQueue`)."""

    def get(self, timeout: float | None = None) -> W_co | None:
        """Return the oldest item, or None after ``timeout`` s."""
        ...


class Handoff(Generic[T]):
    """Bounded FIFO between the stages: ``put`` waits while it is full (no item is ever dropped here)."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"hand-off size must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._queue: queue.Queue[T] = queue.Queue(maxsize)

    def put(self, item: T, timeout: float | None = None) -> bool:
        """Append ``item``, waiting up to ``timeout`` s for room; return False if there was none."""
        try:
            self._queue.put(item, timeout=timeout)
        except queue.Full:
            return False
        return True

    def get(self, timeout: float | None = None) -> T | None:
        """Return the oldest item, waiting up to ``timeout`` s; None if there was none."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def __len__(self) -> int:
        """Return the number of items waiting."""
        return self._queue.qsize()


class Pipeline(Generic[W, P]):
    """Run ``finish(prepare(item))`` for every item of ``source``, in order, on one or two threads.

    Args:
        source: where items come from; polled with a timeout so that :meth:`stop` is noticed.
        prepare: first stage (None = skip the item, e.g. an undecodable image).
        finish: second stage, called in the source's order.
        on_error: called with an exception a stage raised; the item is skipped. Return False to end that
            stage's thread quietly (the process is shutting down).
        pipelined: two threads with a hand-off of ``depth`` prepared items between them; else one thread.
        depth: prepared items that may wait for the second stage.
        name: thread name prefix.
    """

    def __init__(
        self,
        source: Source[W],
        prepare: Callable[[W], P | None],
        finish: Callable[[P], None],
        on_error: Callable[[BaseException], bool],
        *,
        pipelined: bool = True,
        depth: int = 1,
        name: str = "pipeline",
    ) -> None:
        self.source = source
        self.prepare = prepare
        self.finish = finish
        self.on_error = on_error
        self.pipelined = pipelined
        self.handoff: Handoff[P] = Handoff(depth)
        self._stop = threading.Event()
        self._prepare_done = threading.Event()
        self._busy = 0
        self._lock = threading.Lock()
        if pipelined:
            self._threads = [
                threading.Thread(target=self._prepare_loop, name=f"{name}-prepare", daemon=True),
                threading.Thread(target=self._finish_loop, name=f"{name}-finish", daemon=True),
            ]
        else:
            self._threads = [threading.Thread(target=self._sequential_loop, name=name, daemon=True)]

    def start(self) -> Pipeline[W, P]:
        """Start the stage threads."""
        for thread in self._threads:
            thread.start()
        return self

    @property
    def in_flight(self) -> int:
        """Return the items taken from the source and not finished yet (in a stage or the hand-off)."""
        with self._lock:
            return self._busy

    def stop(self, timeout: float = 60.0) -> bool:
        """Take no new item; finish the items already taken (in work or prepared); return True if done."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout)
        return not any(thread.is_alive() for thread in self._threads)

    def _take(self) -> W | None:
        item = self.source.get(timeout=_POLL_S)
        if item is not None:
            with self._lock:
                self._busy += 1
        return item

    def _done(self) -> None:
        with self._lock:
            self._busy -= 1

    def _guarded(self, call: Callable[[], T]) -> tuple[bool, T | None]:
        """Return (keep running, call's value or None if it raised)."""
        try:
            return True, call()
        except Exception as exc:  # one item must not end the stage
            return self.on_error(exc), None

    def _sequential_loop(self) -> None:
        while not self._stop.is_set():
            item = self._take()
            if item is None:
                continue
            keep, prepared = self._guarded(partial(self.prepare, item))
            if keep and prepared is not None:
                keep, _ = self._guarded(partial(self.finish, prepared))
            self._done()
            if not keep:
                self._stop.set()
                return

    def _prepare_loop(self) -> None:
        try:
            while not self._stop.is_set():
                item = self._take()
                if item is None:
                    continue
                keep, prepared = self._guarded(partial(self.prepare, item))
                if prepared is None:
                    self._done()
                else:  # wait for room: the second stage may be slower, never drop what was taken
                    while not self.handoff.put(prepared, timeout=_POLL_S):
                        if not self._threads[1].is_alive():
                            self._done()
                            return
                if not keep:
                    self._stop.set()
                    return
        finally:
            self._prepare_done.set()

    def _finish_loop(self) -> None:
        while True:
            prepared = self.handoff.get(timeout=_POLL_S)
            if prepared is None:
                if self._prepare_done.is_set() and not len(self.handoff):
                    return
                continue
            keep, _ = self._guarded(partial(self.finish, prepared))
            self._done()
            if not keep:
                self._stop.set()
                return
