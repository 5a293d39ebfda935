"""Benchmark the loop detector: per-stage latency at growing map sizes, memory and disk per keyframe.

How the maps are built (fast, yet with real descriptors): a synthetic TD2-style drive is rendered
(``make_sequence``) and XFeat features of ``base_frames`` distinct frames of its first laps are
extracted. Each map entry is one base frame's feature set augmented at random: a random 40-80% of its
keypoints kept, keypoints jittered by 0.5 px, descriptors perturbed by Gaussian noise and
re-normalised. Its real VLAD descriptor and node embedding are computed, and the entries are written
in bulk through :class:`~loopgnn_ros.core.store.MapStore` (beyond the first ``pool_size`` entries an
entry perturbs a pooled entry's VLAD descriptor and reuses its embedding and features, so 50k maps
build in minutes); the detector then loads the map into its
index the way the node reloads a map file. Query keyframes are later frames of the same drive (a
revisit of the mapped places), processed through the real :class:`LoopDetector` from the prepared
image, so every stage (extract, VLAD, embedding, retrieval, clique + GNN, verification) is timed by
the detector itself (``DetectionResult.timings_ms``); ``total_cpu`` is the CPU time of the thread
that ran the keyframe (with one thread, the cost without the other processes' contention). To keep
disk use bounded, maps larger than ``full_features_max`` store only ``light_keypoints`` keypoints per
entry (their retrieval, embedding and GNN costs are unchanged; their verification figures are flagged
as not representative).

Modules: ``config`` (`BenchConfig`), ``maps`` (rendered source frames and map stores), ``runner``
(`run_bench`), ``live`` (the detector node under replay, `run_live`), ``probe`` (what the cores deliver
when all run, printed beside the load average) and ``report`` (targets and the text report).
"""

from __future__ import annotations

from loopgnn_ros.learn.bench.config import BenchConfig
from loopgnn_ros.learn.bench.live import LiveConfig, free_domain, run_live
from loopgnn_ros.learn.bench.maps import (
    SourceFrames,
    augment_features,
    build_map,
    render_source,
    scaled_dataset,
)
from loopgnn_ros.learn.bench.report import TARGETS, Target, evaluate_targets, format_report
from loopgnn_ros.learn.bench.runner import BENCH_SCHEMA_VERSION, latency_stats, rss_bytes, run_bench

__all__ = [
    "BENCH_SCHEMA_VERSION",
    "TARGETS",
    "BenchConfig",
    "LiveConfig",
    "SourceFrames",
    "Target",
    "augment_features",
    "build_map",
    "evaluate_targets",
    "format_report",
    "free_domain",
    "latency_stats",
    "render_source",
    "rss_bytes",
    "run_bench",
    "run_live",
    "scaled_dataset",
]
