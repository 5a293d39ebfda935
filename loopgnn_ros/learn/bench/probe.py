"""What the machine's cores deliver together: one compute kernel timed alone, then on every core at once.

A "2-core" virtual machine may deliver less than two cores of arithmetic when both run: its vCPUs can be
hyper-threads of one physical core, or share it with other guests. The benchmark's latency and live figures
depend on that, so it prints the probe beside the load average. The kernel is verification's own: the
product of two 2048 x 64 float32 descriptor matrices (one BLAS thread), timed on one thread and then on
``threads`` threads at once (NumPy releases the GIL inside the product).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

__all__ = ["descriptor_product", "probe_cores"]


def descriptor_product(keypoints: int = 2048, dim: int = 64, seed: int = 0) -> Callable[[], None]:
    """Return a call computing one ``keypoints x dim`` by ``dim x keypoints`` float32 product."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((keypoints, dim)).astype(np.float32)
    b = rng.standard_normal((keypoints, dim)).astype(np.float32)
    out = np.empty((keypoints, keypoints), np.float32)

    def run() -> None:
        np.matmul(a, b.T, out=out)

    return run


def _usable_cpus() -> int:
    """Return the CPUs this process may run on (its affinity mask where the OS has one)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def _run(work: Callable[[], None], repeats: int) -> None:
    for _ in range(repeats):
        work()


def probe_cores(
    work_factory: Callable[[], Callable[[], None]] = descriptor_product,
    threads: int | None = None,
    repeats: int = 100,
    kernel: str = "2048x64 @ 64x2048 float32 product, one BLAS thread",
) -> dict[str, Any]:
    """Time ``work`` on one thread, then on ``threads`` threads at once (default: the usable CPUs).

    Each thread gets its own ``work_factory()`` (its own buffers) and one warm-up call. ``alone_ms`` is the
    wall time of ``repeats`` calls on one thread, divided by ``repeats``; ``together_ms`` the wall time until
    every thread has made ``repeats`` calls, divided by ``repeats``. ``effective_cores = threads * alone_ms /
    together_ms`` is how many cores' worth of that work the machine delivered with every thread running
    (``threads`` where the cores do not share, 1 where the threads take turns). ``kernel`` names the work
    in the result.
    """
    count = max(1, int(threads if threads is not None else _usable_cpus()))
    start = threading.Barrier(count + 1)
    with threadpool_limits(1, user_api="blas"):
        work = work_factory()
        work()
        tic = time.perf_counter()
        _run(work, repeats)
        alone = (time.perf_counter() - tic) * 1e3 / repeats
        works = [work_factory() for _ in range(count)]

        def one(i: int) -> None:
            works[i]()
            start.wait()
            _run(works[i], repeats)

        pool = [threading.Thread(target=one, args=(i,), name=f"probe-{i}") for i in range(count)]
        for thread in pool:
            thread.start()
        start.wait()
        tic = time.perf_counter()
        for thread in pool:
            thread.join()
        together = (time.perf_counter() - tic) * 1e3 / repeats
    return {
        "kernel": kernel,
        "threads": count,
        "alone_ms": round(alone, 3),
        "together_ms": round(together, 3),
        "effective_cores": round(count * alone / max(together, 1e-9), 2),
    }
