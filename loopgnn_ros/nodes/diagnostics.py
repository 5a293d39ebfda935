"""``/diagnostics`` of the detector node: its key/values and the DiagnosticArray carrying them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["detector_diagnostics", "diagnostic_array", "percentile"]


def percentile(values: Sequence[float], q: float) -> float:
    """Return the ``q``-th percentile of ``values`` (0 for none)."""
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if values else 0.0


def detector_diagnostics(
    *,
    keyframes: int,
    map_keyframes: int,
    loop_closures: int,
    candidates_followed: int,
    queue_depth: int,
    dropped_keyframes: int,
    pairing_unmatched: int,
    skipped: Mapping[str, int],
    latency: Mapping[str, Sequence[float]],
    extra: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Return the key/values of the detector's diagnostic status: counters, skips, stage latencies.

    ``candidates_followed`` counts candidates put up for verification below the score threshold because
    they continue a loop just confirmed (:mod:`loopgnn_ros.core.sequence_guide`). ``extra`` values
    (sessions, clock jumps, map writes) follow the counters.
    """
    values = {
        "keyframes": str(keyframes),
        "map_keyframes": str(map_keyframes),
        "loop_closures": str(loop_closures),
        "candidates_followed": str(candidates_followed),
        "queue_depth": str(queue_depth),
        "dropped_keyframes": str(dropped_keyframes),
        "pairing_unmatched": str(pairing_unmatched),
        "skipped_total": str(sum(skipped.values())),
        **(extra or {}),
    }
    for reason, count in sorted(skipped.items()):
        values[f"skipped: {reason}"] = str(count)
    for stage, samples in latency.items():
        window = list(samples)
        values[f"latency_{stage}_ms_mean"] = f"{float(np.mean(window)) if window else 0.0:.2f}"
        if stage in ("total", "in_node"):
            values[f"latency_{stage}_ms_p50"] = f"{percentile(window, 50):.2f}"
            values[f"latency_{stage}_ms_p95"] = f"{percentile(window, 95):.2f}"
    return values


def diagnostic_array(
    name: str, values: Mapping[str, str], stamp: object, problems: int | None = None
) -> object:
    """Return a DiagnosticArray with one status: WARN if inputs were dropped or skipped, else OK.

    ``problems`` counts the dropped or skipped inputs (default: the detector's ``dropped_keyframes`` plus
    ``skipped_total``).
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus()
    status.name = name
    status.hardware_id = "loopgnn_ros"
    if problems is None:
        problems = int(values["dropped_keyframes"]) + int(values["skipped_total"])
    status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
    status.message = "running" if not problems else "running; dropped or skipped inputs (see values)"
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [status]
    return array
