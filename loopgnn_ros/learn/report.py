"""Reports of an evaluation: a Table-I-style text table, the JSON file and PR / efficiency plots."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from loopgnn_ros.core import metrics
from loopgnn_ros.learn.evaluate import EvaluationResult, Metrics, SequenceResult
from loopgnn_ros.learn.methods.feature_cache import safe_name

__all__ = ["format_table", "plot_efficiency", "plot_pr_curves", "write_json"]

_COLUMNS = (
    ("ap", "AP [%]", "pct"),
    ("mr", "MR [%]", "pct"),
    ("ap_all", "AP_all [%]", "pct"),
    ("mr_all", "MR_all [%]", "pct"),
    ("rpe_deg", "RPE [deg]", "f3"),
    ("ate", "ATE [1]", "f3"),
    ("pairs_scored", "scored", "int"),
    ("pairs_verified", "verified", "int"),
    ("closures", "closures", "int"),  # the node's operating point (verifying rows)
    ("closures_false", "false", "int"),
    ("seconds", "time [s]", "f1"),
)


def _cell(value: Any, kind: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if kind == "pct":
        return f"{100.0 * float(value):.2f}"
    if kind == "int":
        return f"{round(float(value))}"
    if kind == "f1":
        return f"{float(value):.1f}"
    return f"{float(value):.3f}"


def _table(title: str, rows: Mapping[str, Metrics]) -> list[str]:
    names = list(rows)
    width = max([len("Model"), *(len(n) for n in names)])
    head = [f"{'Model':<{width}}", *(f"{label:>10}" for _, label, _ in _COLUMNS)]
    lines = [title, "  ".join(head), "-" * (len("  ".join(head)))]
    for name in names:
        cells = [f"{name:<{width}}", *(f"{_cell(rows[name].get(k), kind):>10}" for k, _, kind in _COLUMNS)]
        lines.append("  ".join(cells))
    return lines


def format_table(result: EvaluationResult) -> str:
    """Return the per-sequence tables and the mean table (AP/MR in %, RPE in degrees, ATE unit-free)."""
    lines: list[str] = []
    for seq in result.sequences:
        title = f"{seq.name}: {seq.n_keyframes} keyframes, {seq.n_loops} ground-truth loop pairs"
        lines += _table(title, {n: r.metrics for n, r in seq.runs.items()})
        lines += [f"  skipped {name}: {why}" for name, why in seq.skipped.items()]
        lines.append("")
    if len(result.sequences) > 1:
        lines += _table(f"mean over {len(result.sequences)} sequences", result.mean())
        lines.append("")
    return "\n".join(lines)


def write_json(result: EvaluationResult, path: Path) -> None:
    """Write the result JSON (AP/MR as fractions, every ``METRIC_KEYS`` key, null where it does not apply)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8")


def plot_pr_curves(sequence: SequenceResult, folder: Path) -> Path:
    """Draw the precision-recall curve of every method on one sequence; return the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for name, run in sequence.runs.items():
        if run.labels.size == 0 or not run.labels.any():
            continue
        curve = metrics.pr_curve(run.labels, run.pairs.score)
        ap = run.metrics["ap"]
        label = f"{name} (AP {100 * float(ap):.1f}%)" if ap is not None else name
        ax.step([0.0, *curve.recall.tolist()], [1.0, *curve.precision.tolist()], where="post", label=label)
    ax.set_xlabel("recall (scored pairs)")
    ax.set_ylabel("precision")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{sequence.name}: precision-recall")
    if sequence.runs:
        ax.legend(loc="lower left", fontsize="small")
    path = folder / f"pr_{safe_name(sequence.name)}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_efficiency(
    name: str,
    curves: Mapping[str, Sequence[Mapping[str, Any]]],
    reference: Mapping[str, Any] | None,
    path: Path,
) -> Path:
    """Draw AP against verified pairs (log x): a line per loopgnn-ransac curve, the xfeat-ransac point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for label, curve in curves.items():
        xs = [p["pairs_verified"] for p in curve if p.get("ap") is not None]
        ys = [100 * p["ap"] for p in curve if p.get("ap") is not None]
        ax.plot(xs, ys, marker="o", label=label)
    if reference is not None and reference.get("ap") is not None:
        ax.plot(
            [reference["pairs_verified"]], [100 * reference["ap"]], marker="s", ls="", label="xfeat-ransac"
        )
    ax.set_xscale("log")
    ax.set_xlabel("# verified keyframe pairs")
    ax.set_ylabel("AP [%]")
    ax.set_ylim(0, 100)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"{name}: efficiency")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
