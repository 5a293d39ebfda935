"""The benchmark's targets and its human-readable report (pure functions of the results JSON)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["LIVE_MIN_FRAMES", "TARGETS", "Target", "evaluate_targets", "format_report"]


@dataclass(frozen=True)
class Target:
    """A performance target: ``figure`` (a dotted path in the results) must be ``<= limit``.

    With ``at_least`` it must be ``>= limit`` (a rate).
    """

    name: str
    figure: str
    limit: float
    unit: str
    at_least: bool = False


#: the targets of issue 14 on the project's 2-core CPU
TARGETS = (
    Target("p95 per keyframe excl. extraction @10k", "latency.10000.total_excl_extract.p95", 30.0, "ms"),
    Target("p95 per keyframe excl. extraction @50k", "latency.50000.total_excl_extract.p95", 40.0, "ms"),
    Target("retrieval p95 @50k", "latency.50000.retrieval.p95", 5.0, "ms"),
    Target("retrieval recall of the searched exact top-K @50k", "recall.50000", 0.99, "", at_least=True),
    Target("end-to-end p95 with extraction", "latency.largest_full.total.p95", 120.0, "ms"),
    Target("RAM growth per keyframe", "memory.largest.ram_per_keyframe_kb", 32.0, "KB"),
    Target("live sustained, >= 300 kf without drops", "live.sustained_kf_per_s", 15.0, "kf/s", at_least=True),
)

#: keyframes a live run needs for its sustained rate to count against the target
LIVE_MIN_FRAMES = 300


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
    if parts[0] == "live":
        live = results.get("live")
        if not live or int(live.get("frames", 0)) < LIVE_MIN_FRAMES:
            return None
        return float(live[parts[1]])
    if parts[0] == "recall":
        entry = results.get("sizes", {}).get(parts[1])
        if entry is None:
            return None
        # the figure: the approximate search (sq8 codes) against the exact search of the same PCA
        # space with the same re-rank; a flat or exact search is its own exact top-K, so the stricter recall
        # of the exact raw top-K stands in (both are printed with the sizes)
        only = entry["retrieval_only_ms"]
        return float(only.get("recall_of_flat", only["recall_of_exact"]))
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
        met = value is not None and (value >= target.limit if target.at_least else value <= target.limit)
        status = "not measured" if value is None else ("pass" if met else "miss")
        entry = {
            "name": target.name,
            "figure": target.figure,
            "limit": target.limit,
            "unit": target.unit,
            "value": value,
            "status": status,
        }
        if target.at_least:
            entry["at_least"] = True
        if target.figure.startswith("live.") and results.get("live"):
            entry["load_average"] = results["live"].get("load_average")
        elif "environment" in results:
            entry["load_average"] = results["environment"].get("load_average")
        out.append(entry)
    return out


def _probe_line(probe: dict[str, Any] | None) -> list[str]:
    """Return the report line of the core probe (none for results written before it existed)."""
    if not probe:
        return []
    return [
        f"cores: {probe['kernel']} {probe['alone_ms']:.2f} ms alone, {probe['together_ms']:.2f} ms on "
        f"{probe['threads']} threads at once: {probe['effective_cores']:.2f} cores' worth"
    ]


def format_report(results: dict[str, Any]) -> str:
    """Return the human-readable tables of a benchmark result."""
    lines = [
        f"loopgnn bench ({results['config']['extractor']}, scorer {results['scorer']}, "
        f"weights {results['scorer_weights']}, load average {results['environment']['load_average']})",
        *_probe_line(results["environment"].get("compute_probe")),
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
            + (f", of the exact PCA top-K {only['recall_of_flat']:.3f}" if "recall_of_flat" in only else "")
        )
        by_pairs = entry.get("keyframes_by_pairs_verified", {})
        if by_pairs:
            counts = ", ".join(f"{pairs}: {n}" for pairs, n in by_pairs.items())
            lines.append(f"{size:>7} keyframes by pairs verified ({counts})")
        lines.append("")
    live = results.get("live")
    if live:
        lines.append(
            f"live replay (detector node over DDS, {live.get('frames')} keyframes over "
            f"{live.get('path_m', 0.0):.0f} m, queue {live.get('queue_size')}, frames "
            f"{'x'.join(map(str, live.get('image_size', [])))} prepared at "
            f"{'x'.join(map(str, live.get('prepared_size', [])))}):"
        )
        lines.append(
            f"  {'offered':>7} {'mode':<13} {'sustained':>9} {'processed':>11} {'dropped':>7} "
            f"{'p50 ms':>7} {'p95 ms':>7} {'in-node p95':>11} {'closures':>8}  load"
        )
        for run in live.get("runs", []):
            load = run.get("load_average_1min", [])
            lines.append(
                f"  {run['offered_kf_per_s']:>7.2f} {run.get('mode', ''):<13} "
                f"{run.get('sustained_kf_per_s', 0.0):>9.2f} {run['processed']:>5}/{run['offered']:<5} "
                f"{run['dropped']:>7} {run['latency_total_ms_p50']:>7.0f} "
                f"{run['latency_total_ms_p95']:>7.0f} "
                f"{run.get('latency_in_node_ms_p95', 0.0):>11.0f} {run.get('closures', 0):>8}  {load}"
            )
        lines.append(
            f"  highest offered rate without drops ({live.get('sustained_mode', 'node defaults')}): "
            f"{live.get('sustained_kf_per_s')} kf/s; by mode {live.get('sustained_by_mode', {})}"
        )
        lines.append("")
    lines.append("targets:")
    for t in results["targets"]:
        value = "-" if t["value"] is None else f"{t['value']:.3f}" if not t["unit"] else f"{t['value']:.2f}"
        sign = ">=" if t.get("at_least") else "<="
        load = f"  (load average {t['load_average']})" if t.get("load_average") else ""
        lines.append(
            f"  {t['name']:<42} {value:>9} {t['unit']:<4} {sign} {t['limit']:g}  {t['status']}{load}"
        )
    return "\n".join(lines)
