"""Overload: keyframes at 3x the rate the detector sustains; bounded queue, flat memory, counted drops.

Scaled down for CI: about 20 s of overload instead of a minute.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_io import (
    REPO,
    DetectorIo,
    circle_pose,
    detector_args,
    fit_vocabulary,
    lap_column,
    panorama,
    proc_rss_kb,
    view,
)

import msg_adapters as ma

STEPS = 24  # frames per lap; every frame is a keyframe, later laps revisit earlier places
QUEUE = 4
OVERLOAD_S = 20.0


def _accounted(io: DetectorIo) -> int:
    keys = ("keyframes", "dropped_keyframes", "pairing_unmatched", "skipped_total")
    return sum(io.diag(key) for key in keys)


@pytest.mark.ros
@pytest.mark.slow
def test_overload_drops_oldest_with_bounded_queue_and_flat_memory(
    ros_context: Any, ros_process: Any, spin_until: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    pano = panorama(seed=11)
    vocabulary = fit_vocabulary(tmp_path / "vlad_xfeat.npz", pano)
    args = detector_args(vocabulary, tmp_path / "map.db", queue_size=QUEUE)
    detector = ros_process(args, cwd=str(REPO))
    io = DetectorIo(ros_context)
    t0, dt = 11_000_000_000_000, 100_000_000
    index = 0

    def publish() -> None:
        nonlocal index
        step = index + 0.3 * (index // STEPS)  # each lap a little shifted: revisits, not copies
        io.frame(t0 + index * dt, circle_pose(step, STEPS, 1.6), view(pano, lap_column(step, STEPS)))
        index += 1

    try:
        assert io.wait(spin_until, io.connected, 90.0), "detector did not come up"
        for _ in range(3):
            io.camera_info(t0 - dt)
            io.pause(spin_until, 0.3)
        # warm up at a gentle pace and measure what the node sustains
        for _ in range(4):
            publish()
            assert io.wait(spin_until, lambda: len(io.keyframes) >= index, 60.0)
        assert io.wait(spin_until, lambda: io.diag("keyframes") >= index, 10.0)
        mean_ms = float(io.diagnostics[-1]["latency_total_ms_mean"])
        period = max(mean_ms / 1e3 / 3.0, 0.03)  # 3x the sustained rate
        warm = index

        rss: list[tuple[float, int]] = []
        queue_depths: list[int] = []
        started = time.monotonic()
        next_at = started
        while time.monotonic() - started < OVERLOAD_S:
            publish()
            next_at += period
            while time.monotonic() < next_at:
                spin_until(io.node, lambda: False, min(0.02, max(next_at - time.monotonic(), 0.0)))
            if io.diagnostics:
                queue_depths.append(io.diag("queue_depth"))
            if not rss or time.monotonic() - rss[-1][0] > 0.5:
                rss.append((time.monotonic() - started, proc_rss_kb(detector.pid)))
        offered = index
        assert io.wait(
            spin_until,
            lambda: _accounted(io) >= offered - 1 and io.diag("queue_depth") == 0,
            90.0,
        ), f"offered {offered}: {io.diagnostics[-1] if io.diagnostics else 'no diagnostics'}"
        io.pause(spin_until, 0.5)
        diag = io.diagnostics[-1]
        detector.send_signal(signal.SIGINT)
        detector.communicate(timeout=30)
    finally:
        io.node.destroy_node()

    processed, dropped = int(diag["keyframes"]), int(diag["dropped_keyframes"])
    overload = offered - warm
    settled_mb = [kb / 1024 for t, kb in rss if t > OVERLOAD_S / 4]
    print(  # the figures behind the README's "Failure behaviour" (pytest -s shows them)
        f"overload: {overload} frames in {OVERLOAD_S:.0f} s at {1 / period:.1f} Hz (3x {mean_ms:.0f} ms), "
        f"processed {processed}, dropped {dropped}, unpaired {diag['pairing_unmatched']}, "
        f"max queue {max(queue_depths)}, RSS {min(settled_mb):.0f}-{max(settled_mb):.0f} MB, "
        f"closures {len(io.closures)}"
    )
    assert overload >= 30, f"only {overload} frames offered: the publisher could not keep up"
    # queue bounded, overflow counted and visible in /diagnostics
    assert max(queue_depths) <= QUEUE and max(queue_depths) >= QUEUE - 1
    assert dropped > 0 and processed < 0.6 * overload, (processed, dropped, overload)
    # every frame is accounted for: processed, dropped from the work queue, or counted unpaired
    # (under overload the image callbacks lag behind odometry, so some frames lose their partner)
    assert (
        offered - 1
        <= processed + dropped + int(diag["pairing_unmatched"]) + int(diag["skipped_total"])
        <= offered
    )
    assert diag["dropped_keyframes"] == str(dropped) and int(diag["skipped_total"]) <= 1
    # every published keyframe is a processed one, ids contiguous, time order kept
    ids = [int(k.id) for k in io.keyframes]
    assert ids == list(range(len(ids))) and len(ids) == processed
    stamps = [ma.header_stamp_ns(k) for k in io.keyframes]
    assert stamps == sorted(stamps)
    # memory flat: after the first quarter (buffers filled) the resident size stays within a band
    settled = [kb for t, kb in rss if t > OVERLOAD_S / 4]
    assert len(settled) >= 10 and min(settled) > 0
    assert (max(settled) - np.median(settled[: len(settled) // 3])) / 1024 < 60.0, rss
    # loops are still found among the keyframes that were processed
    assert io.closures, "no loop closure under overload"
    by_id = dict(zip(ids, stamps, strict=True))
    for c in io.closures:
        q, m = (by_id[int(c.query_id)] - t0) // dt, (by_id[int(c.match_id)] - t0) // dt  # frame indices
        at_q, at_m = q + 0.3 * (q // STEPS), m + 0.3 * (m // STEPS)
        gap = abs(at_q - at_m) % STEPS
        assert min(gap, STEPS - gap) <= 2.0, (q, m)  # views 2 steps apart still overlap by a third
