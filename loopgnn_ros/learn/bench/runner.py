"""Run the offline benchmark (per-stage latency at growing map sizes, memory, disk) and the live one.

How the maps are built and queried is described in :mod:`loopgnn_ros.learn.bench`.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import logging
import math
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.detector import STAGES, DetectorConfig, LoopDetector
from loopgnn_ros.core.features import Extractor, create_extractor
from loopgnn_ros.core.index import VladIndex
from loopgnn_ros.core.reduced_search import SEARCH_KINDS
from loopgnn_ros.core.scoring import CliqueScorer
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.store import MapStore
from loopgnn_ros.core.types import Keyframe
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.learn.bench.config import BenchConfig
from loopgnn_ros.learn.bench.live import LiveConfig, run_live
from loopgnn_ros.learn.bench.maps import MAP_START_NS, SourceFrames, build_map, render_source
from loopgnn_ros.learn.bench.probe import probe_cores
from loopgnn_ros.learn.bench.report import evaluate_targets

__all__ = ["BENCH_SCHEMA_VERSION", "latency_stats", "rss_bytes", "run_bench"]

_LOG = logging.getLogger(__name__)

#: version of the JSON layout written by ``loopgnn bench --json``
BENCH_SCHEMA_VERSION = 1


def rss_bytes(*, trim: bool = True) -> int:
    """Return this process's resident set size in bytes (``VmRSS`` of ``/proc/self/status``).

    With ``trim`` freed heap memory is first handed back to the OS (glibc ``malloc_trim``), so the
    figure counts what is retained rather than what the allocator keeps cached.
    """
    if trim:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6").malloc_trim(0)
    return _status_kb("VmRSS") * 1024


def _status_kb(key: str) -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(f"{key}:"):
                return int(line.split()[1])
    except OSError:
        pass
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) if key == "VmHWM" else 0


def latency_stats(values: Sequence[float]) -> dict[str, float]:
    """Return ``{"p50", "p95", "max", "mean", "n"}`` of a sample (zeros when empty)."""
    if not values:
        return {"p50": 0.0, "p95": 0.0, "max": 0.0, "mean": 0.0, "n": 0}
    arr = np.asarray(values, dtype=np.float64)
    return {
        "p50": round(float(np.percentile(arr, 50)), 3),
        "p95": round(float(np.percentile(arr, 95)), 3),
        "max": round(float(arr.max()), 3),
        "mean": round(float(arr.mean()), 3),
        "n": len(values),
    }


def _map_file_bytes(path: Path | None) -> int:
    if path is None:
        return 0
    total = 0
    for suffix in ("", "-wal", "-shm"):
        candidate = Path(f"{path}{suffix}")
        if candidate.exists():
            total += candidate.stat().st_size
    return total


def _recall(found: npt.NDArray[np.int64], truth: npt.NDArray[np.int64]) -> float:
    return len(set(found.tolist()) & set(truth.tolist())) / max(len(truth), 1)


def _retrieval_comparison(
    store: MapStore,
    detector: LoopDetector,
    queries: npt.NDArray[np.float32],
) -> dict[str, Any]:
    """Time retrieval alone: the detector's search, and the exact raw search (whose top-K it recalls).

    With an approximate search of the PCA space (``sq8``, ``sq16``, ``hnsw``) the recall of that space's
    exact top-K (``flat``, the space the detector searches) is reported too.
    """
    searched = []
    for vec in queries:
        tic = time.perf_counter()
        detector.index.query(vec)
        searched.append((time.perf_counter() - tic) * 1e3)
    retrieval = detector.config.retrieval
    references = {"exact": dataclasses.replace(retrieval, search="exact", rerank=0, raw_dtype="float32")}
    if retrieval.search in SEARCH_KINDS and retrieval.search != "flat":  # approximates flat
        references["flat"] = dataclasses.replace(retrieval, search="flat")
    out: dict[str, Any] = {
        "search": retrieval.search,
        "rerank": retrieval.rerank,
        "searched": latency_stats(searched),
    }
    for name, reference in references.items():
        index = VladIndex(
            detector.index.dim,
            reference,
            initial_capacity=len(store),
            projection=detector.vocabulary.projection,
        )
        rows = list(store.vlad_descriptors())
        for start in range(0, len(rows), 4096):
            ids, stamps, vlads = zip(*rows[start : start + 4096], strict=True)
            index.extend(list(ids), list(stamps), np.stack(vlads))
        del rows
        times, recall = [], []
        for vec in queries:
            tic = time.perf_counter()
            truth, _ = index.query(vec)
            times.append((time.perf_counter() - tic) * 1e3)
            recall.append(_recall(detector.index.query(vec)[0], truth))
        del index
        out[name] = latency_stats(times)
        out[f"recall_of_{name}"] = round(float(np.mean(recall)), 4) if recall else 0.0
    return out


def _bench_size(  # noqa: PLR0917 - internal
    n_keyframes: int,
    source: SourceFrames,
    make_detector: Callable[[MapStore], LoopDetector],
    vocabulary: VladVocabulary,
    scorer: CliqueScorer,
    config: BenchConfig,
    workdir: Path,
) -> dict[str, Any]:
    path = workdir / f"map_{n_keyframes}.db"
    tic = time.perf_counter()
    store = build_map(path, n_keyframes, source, vocabulary, scorer, config)
    build_s = time.perf_counter() - tic
    store.close()  # truncates the write-ahead log: the map's size is the file's, as after the queries' flush
    disk_map = _map_file_bytes(path)

    rss_before = rss_bytes()
    store = MapStore(path, cache_size=16, descriptor_dtype=config.descriptor_dtype)
    detector = make_detector(store)
    rss_loaded = rss_bytes()
    samples: dict[str, list[float]] = {stage: [] for stage in (*STAGES, "total_excl_extract", "total_cpu")}
    verified, closures, candidates = [], [], []
    query_vlads = []
    for q, (image, pose) in enumerate(zip(source.query_images, source.query_poses, strict=True)):
        keyframe = Keyframe(detector.next_id, MAP_START_NS + (n_keyframes + 100 + q) * 100_000_000, pose)
        cpu = time.thread_time()
        result = detector.process(keyframe, image)
        samples["total_cpu"].append((time.thread_time() - cpu) * 1e3)
        for stage in STAGES:
            samples[stage].append(result.timings_ms.get(stage, 0.0))
        samples["total_excl_extract"].append(result.timings_ms["total"] - result.timings_ms["extract"])
        verified.append(sum(c.verified for c in result.candidates))
        candidates.append(len(result.candidates))
        closures.append(len(result.closures))
        query_vlads.append(detector.index.descriptors([keyframe.id])[0])
    rss_after = rss_bytes()
    store.flush()
    disk_after = _map_file_bytes(path)
    n_total = len(store)
    queries = np.asarray(query_vlads, dtype=np.float32)
    reps = max(1, math.ceil(config.exact_retrieval_queries / len(queries)))
    retrieval = _retrieval_comparison(store, detector, np.tile(queries, (reps, 1)))
    store.close()
    del detector
    if not config.keep_maps:
        for suffix in ("", "-wal", "-shm"):
            Path(f"{path}{suffix}").unlink(missing_ok=True)
    full = n_keyframes <= config.full_features_max
    return {
        "keyframes": n_keyframes,
        "features_stored": "full" if full else f"light ({config.light_keypoints} keypoints per entry)",
        "build_s": round(build_s, 2),
        "latency_ms": {stage: latency_stats(values) for stage, values in samples.items()},
        "retrieval_only_ms": retrieval,
        "pairs_verified_per_keyframe": round(float(np.mean(verified)), 3),
        # how many keyframes verified 0, 1, 2, ... pairs: the latency tail is the keyframes verifying several
        "keyframes_by_pairs_verified": {str(k): verified.count(k) for k in sorted(set(verified))},
        "candidates_per_keyframe": round(float(np.mean(candidates)), 3),
        "closures_per_keyframe": round(float(np.mean(closures)), 3),
        "memory": {
            "rss_before_load_mb": round(rss_before / 2**20, 1),
            "rss_loaded_mb": round(rss_loaded / 2**20, 1),
            "rss_after_queries_mb": round(rss_after / 2**20, 1),
            "ram_per_keyframe_kb": round((rss_loaded - rss_before) / n_keyframes / 1024, 2),
        },
        "disk": {
            "map_bytes": disk_map,
            "map_per_keyframe_kb": round(disk_map / n_keyframes / 1024, 2),
            "real_keyframe_kb": round((disk_after - disk_map) / max(n_total - n_keyframes, 1) / 1024, 2),
        },
    }


def _make_scorer(name: str, backend: str) -> tuple[CliqueScorer, str]:
    """Return the scorer and where its weights came from."""
    from loopgnn_ros.core.scoring import create_scorer

    if name not in ("loopgnn", "pair-netvlad"):
        return create_scorer(name), "none"
    from loopgnn_ros.core.model.scorer import shipped_checkpoint_path

    path = shipped_checkpoint_path(name)
    if path.is_file():
        return create_scorer(name, path, backend=backend), str(path)
    import torch

    from loopgnn_ros.core.model.checkpoint import CheckpointInfo
    from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig
    from loopgnn_ros.core.model.scorer import GnnScorer

    torch.manual_seed(0)
    model_config = ModelConfig(depth=6 if name == "loopgnn" else 0)
    _LOG.warning("no shipped %s checkpoint: timing a randomly initialised network of the same size", name)
    return GnnScorer(LoopGNN(model_config), CheckpointInfo(model_config)), "random-init (no checkpoint)"


def _make_extractor(config: BenchConfig) -> Extractor:
    """Return the bench's extractor, with the node's ONNX Runtime threads."""
    return create_extractor(
        config.extractor,
        max_keypoints=config.max_keypoints,
        backend=config.extractor_backend,
        num_threads=config.extractor_threads,
    )


def _limit_threads(num_threads: int) -> None:
    if num_threads <= 0:
        return
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(num_threads)
    threadpool_limits(num_threads)


def run_bench(config: BenchConfig, live: LiveConfig | None = None) -> dict[str, Any]:
    """Run the benchmark (and the live run when ``live`` is given); return the results as JSON data."""
    from loopgnn_ros.core.vlad import shipped_vocabulary_path

    _limit_threads(config.num_threads)
    started = time.perf_counter()
    vocabulary = VladVocabulary.load(shipped_vocabulary_path(config.extractor))
    extractor = _make_extractor(config)
    scorer, weights = _make_scorer(config.scorer, config.scorer_backend)
    source = render_source(config, extractor, live_frames=live.rendered_frames if live else 0)
    detector_config = DetectorConfig(
        extractor=config.extractor,
        extractor_backend=config.extractor_backend,
        retrieval=config.retrieval,
        max_keypoints=config.max_keypoints,
        scorer=scorer.name,
        sequence=dataclasses.replace(SequenceGuideConfig(), depth=config.sequence_depth),
        verification_threads=config.verification_threads,
    )

    def make_detector(store: MapStore) -> LoopDetector:
        return LoopDetector(detector_config, source.intrinsics, extractor, vocabulary, scorer, store)

    own_workdir = config.workdir is None
    workdir = Path(tempfile.mkdtemp(prefix="loopgnn_bench_")) if own_workdir else Path(config.workdir)  # type: ignore[arg-type]
    workdir.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {
        "schema_version": BENCH_SCHEMA_VERSION,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(config).items()},
        "extractor_backend": getattr(extractor, "backend", "torch"),
        "scorer": scorer.name,
        "scorer_backend": getattr(scorer, "backend", "none"),
        "scorer_weights": weights,
        "detector_config": {
            "retrieval": dataclasses.asdict(detector_config.retrieval),
            "verification_method": detector_config.verification.method,
            "score_threshold": detector_config.score_threshold,
            "max_verifications": detector_config.max_verifications,
        },
        "method": __doc__.split("\n\n", 1)[1].replace("\n", " ").strip() if __doc__ else "",
        "environment": {
            "cpus": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()],
            "compute_probe": probe_cores(),
            "python": platform.python_version(),
            "machine": platform.machine(),
        },
        "source": {
            "base_frames": len(source.base_features),
            "queries": len(source.query_images),
            "keypoints_per_base_frame": round(float(np.mean([len(f) for f in source.base_features])), 1),
            "render_and_extract_s": round(source.render_s, 2),
            "extract_ms": latency_stats(source.extract_ms),
        },
        "sizes": {},
    }
    try:
        for n in sorted(set(config.sizes)):
            _LOG.info("bench: map of %d keyframes", n)
            results["sizes"][str(n)] = _bench_size(
                n, source, make_detector, vocabulary, scorer, config, workdir
            )
        if live is not None:
            smallest = results["sizes"][str(min(config.sizes))]["latency_ms"]["total"]["p50"]
            capacity = 1000.0 / max(float(smallest), 1.0)
            results["live"] = run_live(
                source.live_frames, source.dataset, scorer, capacity, live, workdir / "live"
            )
    finally:
        if own_workdir and not config.keep_maps:
            shutil.rmtree(workdir, ignore_errors=True)
    results["environment"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    results["peak_rss_mb"] = round(_status_kb("VmHWM") / 1024, 1)
    results["elapsed_s"] = round(time.perf_counter() - started, 1)
    results["targets"] = evaluate_targets(results)
    return results
