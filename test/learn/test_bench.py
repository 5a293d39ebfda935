"""Tests of ``loopgnn bench``: map-entry augmentation, statistics, targets, the --quick JSON, the live run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.core.detector import STAGES
from loopgnn_ros.core.types import Features
from loopgnn_ros.learn.bench import (
    BENCH_SCHEMA_VERSION,
    TARGETS,
    augment_features,
    evaluate_targets,
    format_report,
    latency_stats,
    rss_bytes,
)


def _features(n: int = 500, seed: int = 0) -> Features:
    rng = np.random.default_rng(seed)
    desc = rng.standard_normal((n, 64)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    kps = rng.uniform(0, 511, (n, 2)).astype(np.float32)
    return Features(kps, desc, rng.random(n).astype(np.float32), (512, 512))


def test_augmentation_keeps_a_jittered_subset() -> None:
    feats = _features()
    out = augment_features(feats, np.random.default_rng(1), keep_fraction=(0.4, 0.6))
    assert 0.4 * len(feats) - 1 <= len(out) <= 0.6 * len(feats) + 1
    assert out.descriptors.dtype == np.float32 and out.keypoints.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out.descriptors, axis=1), 1.0, atol=1e-5)
    # every kept keypoint is an original one moved by the jitter only, in the original order
    dist = np.linalg.norm(out.keypoints[:, None, :] - feats.keypoints[None, :, :], axis=2)
    nearest = dist.argmin(axis=1)
    assert dist.min(axis=1).max() < 3.0
    assert np.all(np.diff(nearest) > 0)
    cos = np.einsum("ij,ij->i", out.descriptors, feats.descriptors[nearest])
    assert cos.min() > 0.8 and cos.max() < 1.0  # perturbed, still the same descriptors
    capped = augment_features(feats, np.random.default_rng(2), max_keypoints=16)
    assert len(capped) == 16


def test_latency_stats_known_answer() -> None:
    stats = latency_stats([float(v) for v in range(1, 101)])
    assert stats == {"p50": 50.5, "p95": 95.05, "max": 100.0, "mean": 50.5, "n": 100}
    assert latency_stats([])["n"] == 0


def test_rss_is_measured() -> None:
    before = rss_bytes()
    block = np.ones(64 * 2**20 // 8)  # 64 MB touched
    after = rss_bytes()
    assert before > 0 and after - before > 48 * 2**20
    del block


def _results(  # noqa: PLR0917 - one figure per target
    total_excl: float,
    retrieval: float,
    total: float,
    ram: float,
    live: float | None = None,
    recall: float = 1.0,
) -> dict[str, Any]:
    def stage(p95: float) -> dict[str, float]:
        return {"p50": p95 / 2, "p95": p95, "max": p95 * 2}

    def size(stored: str) -> dict[str, Any]:
        return {
            "features_stored": stored,
            "latency_ms": {
                "total_excl_extract": stage(total_excl),
                "retrieval": stage(retrieval),
                "total": stage(total),
            },
            "memory": {"ram_per_keyframe_kb": ram},
            "retrieval_only_ms": {"recall_of_exact": recall},
        }

    results: dict[str, Any] = {"sizes": {"1000": size("full"), "10000": size("full"), "50000": size("light")}}
    if live is not None:
        results["live"] = {"frames": 300, "sustained_kf_per_s": live, "load_average": [1.0, 1.0, 1.0]}
    return results


def test_targets_pass_and_miss() -> None:
    passing = evaluate_targets(_results(20.0, 5.0, 100.0, 20.0, live=15.0, recall=0.99))
    assert [t["status"] for t in passing] == ["pass"] * len(TARGETS)
    missing = evaluate_targets(_results(41.0, 11.0, 121.0, 33.0, live=10.0, recall=0.98))
    assert [t["status"] for t in missing] == ["miss"] * len(TARGETS)
    by_name = {t["name"]: t for t in missing}
    assert by_name["end-to-end p95 with extraction"]["value"] == 121.0  # the largest map with full features
    recall = "retrieval recall of the searched exact top-K @50k"
    assert by_name[recall]["value"] == 0.98  # a flat search: the recall of the exact raw top-K stands in
    approximate = _results(41.0, 11.0, 121.0, 33.0, recall=0.8)
    approximate["sizes"]["50000"]["retrieval_only_ms"]["recall_of_flat"] = 0.995
    by_name = {t["name"]: t for t in evaluate_targets(approximate)}
    assert by_name[recall]["value"] == 0.995 and by_name[recall]["status"] == "pass"  # sq8 against flat
    assert missing[-1]["load_average"] == [1.0, 1.0, 1.0]  # the live target carries its load
    small = evaluate_targets({"sizes": {"200": _results(1, 1, 1, 1)["sizes"]["1000"]}})
    assert [t["status"] for t in small] == ["not measured"] * 4 + ["pass", "pass", "not measured"]
    short = _results(1, 1, 1, 1, live=20.0)
    short["live"]["frames"] = 30  # a burst of 30 keyframes does not count
    assert evaluate_targets(short)[-1]["status"] == "not measured"


@pytest.mark.slow
def test_quick_bench_writes_the_json_schema(tmp_path: Path) -> None:
    from loopgnn_ros.cli import main

    out = tmp_path / "bench.json"
    argv = ["bench", "--quick", "--no-live", "--sizes", "60,150", "--base-frames", "4", "--queries", "3"]
    assert main([*argv, "--json", str(out), "--no-progress", "--workdir", str(tmp_path / "work")]) == 0
    results = json.loads(out.read_text())
    assert results["schema_version"] == BENCH_SCHEMA_VERSION
    assert set(results["sizes"]) == {"60", "150"}
    assert results["source"]["base_frames"] == 4 and results["source"]["keypoints_per_base_frame"] > 100
    probe = results["environment"]["compute_probe"]  # what the cores deliver together, beside the load
    assert probe["threads"] >= 1 and probe["alone_ms"] > 0.0 and probe["effective_cores"] > 0.0
    assert "cores' worth" in format_report(results)
    for size, entry in results["sizes"].items():
        latency = entry["latency_ms"]
        assert set(latency) == {*STAGES, "total_excl_extract", "total_cpu"}
        for stats in latency.values():
            assert stats["n"] == 3 and 0.0 <= stats["p50"] <= stats["p95"] <= stats["max"]
        assert latency["extract"]["p50"] > 0.0 and latency["retrieval"]["max"] > 0.0
        assert latency["total"]["p50"] >= latency["total_excl_extract"]["p50"]
        assert entry["candidates_per_keyframe"] >= 5  # retrieval returned real neighbourhoods
        assert entry["pairs_verified_per_keyframe"] >= 0.0
        by_pairs = entry["keyframes_by_pairs_verified"]  # the queries, by how many pairs each verified
        assert sum(by_pairs.values()) == 3
        mean = sum(int(k) * n for k, n in by_pairs.items()) / 3
        assert abs(mean - entry["pairs_verified_per_keyframe"]) < 1e-3
        assert entry["memory"]["rss_loaded_mb"] > 0
        assert 50 < entry["disk"]["map_per_keyframe_kb"] < 1000  # features on disk: ~0.3 MB per entry
        assert entry["disk"]["map_bytes"] > int(size) * 50_000
        # each query keyframe adds its full feature set (~0.5 MB), measured with the log truncated both times
        assert 100 < entry["disk"]["real_keyframe_kb"] < 2000
        only = entry["retrieval_only_ms"]
        assert set(only) >= {"search", "searched", "exact", "recall_of_exact"}
        # the default search approximates flat's PCA space, so it also reports the recall of flat's top-K
        assert only["search"] == "sq8" and set(only) >= {"flat", "recall_of_flat"}
        assert 0.0 <= only["recall_of_exact"] <= 1.0
        assert 0.9 <= only["recall_of_flat"] <= 1.0  # 8-bit codes of 60 rows: the shortlist holds them all
    assert [t["name"] for t in results["targets"]] == [t.name for t in TARGETS]
    assert {t["status"] for t in results["targets"]} <= {"pass", "miss", "not measured"}
    assert not list((tmp_path / "work").glob("*.db"))  # maps removed unless --keep-maps
    # the exact search of the PCA space is its own reference: only the raw one's recall is reported
    out_flat = tmp_path / "bench_flat.json"
    argv_flat = [*argv[:4], "60", *argv[5:], "--search", "flat", "--json", str(out_flat), "--no-progress"]
    assert main(argv_flat) == 0
    only = json.loads(out_flat.read_text())["sizes"]["60"]["retrieval_only_ms"]
    assert only["search"] == "flat" and "recall_of_flat" not in only
    assert 0.0 <= only["recall_of_exact"] <= 1.0


@pytest.mark.ros
@pytest.mark.slow
def test_live_run_reports_processed_keyframes(ros_domain: int, tmp_path: Path) -> None:
    import torch

    from loopgnn_ros.core.scoring import VerifyAllScorer
    from loopgnn_ros.data.synth import make_sequence
    from loopgnn_ros.learn.bench import LiveConfig, run_live, scaled_dataset

    torch.set_num_threads(1)
    dataset = scaled_dataset(0.5)
    sequence = make_sequence(dataset, seed=1, n_frames=5)
    frames = [sequence.frame(i) for i in range(5)]
    live = run_live(
        frames, dataset, VerifyAllScorer(), 1.0, LiveConfig(frames=5, rates=(1.0,), max_runs=1), tmp_path
    )
    (run,) = live["runs"]
    assert run["offered"] >= 4  # every paired frame became a keyframe
    assert run["processed"] + run["dropped"] == run["offered"] - run["skipped"]
    assert run["processed"] >= 1 and run["latency_total_ms_p50"] > 0.0
    assert live["sustained_kf_per_s"] in (0.0, 1.0)
    assert live["image_size"] == [512, 272] and live["prepared_size"] == [512, 512]  # the node's default size


def test_bench_config_rejects_bad_verification_settings() -> None:
    from loopgnn_ros.learn.bench import BenchConfig

    assert BenchConfig().descriptor_dtype == "float32"  # the node's default
    with pytest.raises(ValueError, match="verification_threads"):
        BenchConfig(verification_threads=0)
    with pytest.raises(ValueError, match="descriptor_dtype"):
        BenchConfig(descriptor_dtype="int8")


def test_live_modes_and_options() -> None:
    import argparse

    from loopgnn_ros.commands import bench as bench_command
    from loopgnn_ros.core.detector import DetectorConfig
    from loopgnn_ros.learn.bench import live as live_module
    from loopgnn_ros.learn.bench import scaled_dataset
    from loopgnn_ros.learn.bench.live import LiveConfig, LiveMode

    for name in ("pipelined", "sequential", "pipelined:1", "sequential:3"):
        assert LiveMode.parse(name).name == name
    assert LiveMode.parse("sequential:1") == LiveMode(pipelined=False, verification_threads=1)
    # a mode without :N runs the detector's own default threads, and its name says no more
    threads = DetectorConfig().verification_threads
    assert LiveMode.parse("pipelined") == LiveMode(True, threads)
    assert LiveMode(True, threads).name == "pipelined"
    for bad in ("parallel", "pipelined:x", "pipelined:0"):
        with pytest.raises(ValueError, match=r"live mode|threads"):
            LiveMode.parse(bad)
    parser = argparse.ArgumentParser()
    bench_command.add_arguments(parser)
    full = bench_command._live_config(parser.parse_args([]))
    assert full.frames == 300 and full.rendered_frames == 900 and full.rates == bench_command.LIVE_RATES
    assert [m.name for m in full.modes] == ["pipelined", "sequential"]
    quick = bench_command._live_config(parser.parse_args(["--quick", "--live-modes", "pipelined:2"]))
    assert quick.stride == 1 and quick.rates == () and quick.modes == (LiveMode(True, 2),)
    assert LiveConfig().modes == (LiveMode(),)  # the node's defaults
    assert full.image_height == DetectorConfig().image_height
    aspect = bench_command._live_config(parser.parse_args(["--live-image-height", "0"]))
    args = live_module._detector_args(scaled_dataset(0.5), None, aspect, LiveMode())
    assert aspect.image_height == 0 and "image_height:=0" in args  # the node keeps the camera's aspect
    with pytest.raises(SystemExit):
        parser.parse_args(["--live-rates", "5,-1"])
