"""The benchmark's targets and its human-readable report (pure functions of the results JSON)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["TARGETS", "Target", "evaluate_targets", "format_report"]


@dataclass(frozen=True)
class Target:
    """A performance target: ``figure`` (a dotted path in the results) must be ``<= limit``."""

    name: str
    figure: str
    limit: float
    unit: str


#: the issue's targets on the project's 2-core CPU
TARGETS = (
    Target("p95 per keyframe excl. extraction @10k", "latency.10000.total_excl_extract.p95", 30.0, "ms"),
    Target("retrieval p95 @50k", "latency.50000.retrieval.p95", 10.0, "ms"),
    Target("end-to-end p95 with extraction", "latency.largest_full.total.p95", 120.0, "ms"),
    Target("RAM growth per keyframe", "memory.largest.ram_per_keyframe_kb", 64.0, "KB"),
)


def _dig(results: dict[str, Any], figure: str) -> float | None:
    parts = figure.split(".")
    if parts[0] == "latency":
        sizes = results.get("sizes", {})
        key = parts[1]
        if key == "largest_full":
            full = [int(k) for k, v in sizes.items() if v["features_stored"] == "full"]
            key = str(max(full)) if full else ""
        entry = sizes.get(key)
        if entry is None:
            return None
        return float(entry["latency_ms"][parts[2]][parts[3]])
    if parts[0] == "memory":
        sizes = results.get("sizes", {})
        if not sizes:
            return None
        largest = sizes[str(max(int(k) for k in sizes))]
        return float(largest["memory"][parts[2]])
    return None


def evaluate_targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Return each target with its measured value and ``pass`` / ``miss`` / ``not measured``."""
    out = []
    for target in TARGETS:
        value = _dig(results, target.figure)
        status = "not measured" if value is None else ("pass" if value <= target.limit else "miss")
        out.append(
            {
                "name": target.name,
                "figure": target.figure,
                "limit": target.limit,
                "unit": target.unit,
                "value": value,
                "status": status,
            }
        )
    return out


def format_report(results: dict[str, Any]) -> str:
    """Return the human-readable tables of a benchmark result."""
    lines = [
        f"loopgnn bench ({results['config']['extractor']}, scorer {results['scorer']}, "
        f"weights {results['scorer_weights']}, load average {results['environment']['load_average']})",
        "",
        f"{'map':>7} {'stage':<20} {'p50 ms':>9} {'p95 ms':>9} {'max ms':>9}",
    ]
    for size, entry in results["sizes"].items():
        for stage, stats in entry["latency_ms"].items():
            lines.append(
                f"{size:>7} {stage:<20} {stats['p50']:>9.2f} {stats['p95']:>9.2f} {stats['max']:>9.2f}"
            )
        only = entry["retrieval_only_ms"]
        for kind in ("searched", "exact"):
            stats = only[kind]
            label = "retrieval " + (only["search"] if kind == "searched" else "exact raw")
            lines.append(
                f"{size:>7} {label:<20} {stats['p50']:>9.2f} {stats['p95']:>9.2f} {stats['max']:>9.2f}"
            )
        lines.append(
            f"{size:>7} verified/kf {entry['pairs_verified_per_keyframe']:.2f}, "
            f"closures/kf {entry['closures_per_keyframe']:.2f}, "
            f"RAM {entry['memory']['ram_per_keyframe_kb']:.1f} KB/kf, "
            f"disk {entry['disk']['map_per_keyframe_kb']:.1f} KB/kf "
            f"(map entries, {entry['features_stored']}), "
            f"{entry['disk']['real_keyframe_kb']:.1f} KB/kf (real keyframes), "
            f"{only['search']} recall of the exact raw top-K {only['recall_of_exact']:.3f}"
        )
        lines.append("")
    live = results.get("live")
    if live:
        lines.append("live replay (detector node over DDS):")
        for run in live.get("runs", []):
            lines.append(
                f"  offered {run['offered_kf_per_s']:.2f} kf/s: processed {run['processed']}/"
                f"{run['offered']}, dropped {run['dropped']}, max queue {run['max_queue_depth']}"
            )
        lines.append(f"  highest keyframe rate without drops: {live.get('sustained_kf_per_s')} kf/s")
        lines.append("")
    lines.append("targets:")
    for t in results["targets"]:
        value = "-" if t["value"] is None else f"{t['value']:.2f}"
        lines.append(f"  {t['name']:<42} {value:>9} {t['unit']:<3} <= {t['limit']:g}  {t['status']}")
    return "\n".join(lines)
