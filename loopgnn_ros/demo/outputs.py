"""Write a demo run's outputs: TUM trajectories, ``loop_closures.csv``, the plot and ``summary.json``."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.demo.evaluation import Evaluation
from loopgnn_ros.demo.session import LiveRun

__all__ = ["plot_run", "write_outputs", "write_tum"]

FloatArray = npt.NDArray[np.float64]


def write_tum(path: Path, stamps: Sequence[int], poses: FloatArray) -> None:
    """Write poses as a TUM trajectory (``t x y z qx qy qz qw``)."""
    from loopgnn_ros.core.geometry import matrix_to_quaternion

    with path.open("w", encoding="utf-8") as stream:
        for stamp, pose in zip(stamps, poses, strict=True):
            q = matrix_to_quaternion(pose[:3, :3])
            t = pose[:3, 3]
            values = [f"{v:.6f}" for v in t] + [f"{v:.8f}" for v in q]
            stream.write(f"{stamp / 1e9:.9f} {' '.join(values)}\n")


def plot_run(path: Path, evaluation: Evaluation, live: LiveRun) -> None:
    """Plot the three trajectories (top view) with loop edges coloured true (green) / false (red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = evaluation
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.plot(ev.gt[:, 0, 3], ev.gt[:, 1, 3], color="black", lw=1.5, label="ground truth")
    ax.plot(
        ev.odometry_aligned[:, 0, 3],
        ev.odometry_aligned[:, 1, 3],
        color="tab:orange",
        lw=1.0,
        label=f"odometry (ATE {ev.ate_odometry_m:.2f} m)",
    )
    ax.plot(
        ev.optimized_aligned[:, 0, 3],
        ev.optimized_aligned[:, 1, 3],
        color="tab:blue",
        lw=1.0,
        label=f"optimised (ATE {ev.ate_optimized_m:.2f} m)",
    )
    index = {kf: k for k, kf in enumerate(ev.ids)}
    shown = {True: False, False: False}
    for closure, ok in zip(live.closures, ev.true_closure, strict=True):
        if closure.query_id not in index or closure.match_id not in index:
            continue
        a, b = ev.gt[index[closure.query_id], :3, 3], ev.gt[index[closure.match_id], :3, 3]
        label = None if shown[ok] else ("true loop" if ok else "false loop")
        shown[ok] = True
        ax.plot(
            [a[0], b[0]], [a[1], b[1]], color="tab:green" if ok else "tab:red", lw=0.8, alpha=0.7, label=label
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("loopgnn demo: synthetic td2")
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(
    out: Path, live: LiveRun, ev: Evaluation, *, frame_rate_hz: float | None = None
) -> dict[str, Any]:
    """Write the demo's files and return the summary (drops: keyframes the full work queue dropped)."""
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / "ground_truth.tum", ev.stamps, ev.gt)
    write_tum(out / "odometry.tum", ev.stamps, ev.odometry)
    write_tum(out / "optimized.tum", ev.stamps, ev.optimized)
    with (out / "loop_closures.csv").open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(
            [
                "query_id",
                "match_id",
                "query_stamp_ns",
                "match_stamp_ns",
                "score",
                "inlier_ratio",
                "inliers",
                "true_positive",
            ]
        )
        for c, ok in zip(live.closures, ev.true_closure, strict=True):
            writer.writerow(
                [
                    c.query_id,
                    c.match_id,
                    c.query_stamp_ns,
                    c.match_stamp_ns,
                    f"{c.score:.4f}",
                    f"{c.inlier_ratio:.4f}",
                    c.inliers,
                    int(ok),
                ]
            )
    plot_run(out / "trajectories.png", ev, live)
    diag = live.diagnostics
    summary = {
        "keyframes": len(ev.ids),
        "loop_closures": len(live.closures),
        "true_positives": int(sum(ev.true_closure)),
        "false_positives": int(len(ev.true_closure) - sum(ev.true_closure)),
        "ate_odometry_m": round(ev.ate_odometry_m, 4),
        "ate_optimized_m": round(ev.ate_optimized_m, 4),
        "latency_ms_p50": float(diag.get("latency_total_ms_p50", "nan")),
        "latency_ms_p95": float(diag.get("latency_total_ms_p95", "nan")),
        "latency_in_node_ms_p50": float(diag.get("latency_in_node_ms_p50", "nan")),
        "latency_in_node_ms_p95": float(diag.get("latency_in_node_ms_p95", "nan")),
        "camera_rate_hz": frame_rate_hz,
        "offered_keyframes": len(ev.ids) + int(diag.get("dropped_keyframes", "0")),
        "dropped_keyframes": int(diag.get("dropped_keyframes", "0")),
        "unpaired_frames": int(diag.get("pairing_unmatched", "0")),
        "skipped_inputs": int(diag.get("skipped_total", "0")),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary
