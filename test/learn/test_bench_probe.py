"""Tests of the benchmark's core probe: a kernel alone, then on every thread at once."""

from __future__ import annotations

import time
from collections.abc import Callable

from loopgnn_ros.learn.bench.probe import descriptor_product, probe_cores


def _sleeping() -> Callable[[], None]:
    """A kernel that waits 5 ms without the GIL: threads overlap fully, whatever the cores."""
    return lambda: time.sleep(0.005)


def _python_loop() -> Callable[[], None]:
    """A kernel of pure Python bytecode: it holds the GIL, so threads take turns."""

    def run() -> None:
        total = 0
        for i in range(40_000):
            total += i * i

    return run


def test_threads_that_overlap_count_as_that_many_cores() -> None:
    probe = probe_cores(_sleeping, threads=3, repeats=8)
    assert probe["threads"] == 3
    assert probe["alone_ms"] >= 5.0
    assert probe["together_ms"] < 2 * probe["alone_ms"]
    assert probe["effective_cores"] > 1.5


def test_threads_that_take_turns_count_as_one_core() -> None:
    probe = probe_cores(_python_loop, threads=2, repeats=6)
    assert probe["together_ms"] > 1.5 * probe["alone_ms"]
    assert probe["effective_cores"] < 1.4


def test_the_default_kernel_is_the_verification_product() -> None:
    probe = probe_cores(descriptor_product, threads=1, repeats=3)
    assert probe["threads"] == 1 and probe["alone_ms"] > 0.0
    assert 0.3 < probe["effective_cores"] < 3.0
    assert "2048x64" in probe["kernel"]
