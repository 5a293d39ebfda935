"""The pose graph node's inbox: batches, the loop bound (in-work batch included), keyframes never dropped."""

from __future__ import annotations

import pytest

from loopgnn_ros.nodes.pose_graph_inbox import Inbox


def test_inbox_batches_and_bounds_the_backlog() -> None:
    inbox = Inbox(max_loops=3)
    for i in range(5):
        inbox.put_keyframe(f"kf{i}")
    assert [inbox.put_loop(i) for i in range(5)] == [True, True, True, False, False]
    assert (inbox.queued_loops, inbox.queued_keyframes, inbox.dropped_loops) == (3, 5, 2)
    batch = inbox.take(timeout=0.0)
    assert batch.keyframes == [f"kf{i}" for i in range(5)] and batch.loops == [2, 3, 4]  # oldest dropped
    assert inbox.queued_loops == 3  # the batch in work still counts
    assert not inbox.put_loop(5) and inbox.queued_loops == 3  # the whole allowance is in work: refused
    inbox.done()
    assert inbox.queued_loops == 0 and inbox.peak_loops == 3 and inbox.dropped_loops == 3
    assert inbox.put_loop(6) and inbox.take(0.0).loops == [6]
    inbox.done()
    inbox.close()
    assert not inbox.take(timeout=5.0)  # closed: returns at once, empty
    with pytest.raises(ValueError):
        Inbox(0)
