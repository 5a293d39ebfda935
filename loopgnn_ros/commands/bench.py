"""``loopgnn bench``: per-stage latency at growing map sizes, memory, disk, and the live keyframe rate."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from loopgnn_ros.core.features.base import BACKENDS
from loopgnn_ros.core.index import RAW_DTYPES, SEARCHES
from loopgnn_ros.core.store import DESCRIPTOR_DTYPES
from loopgnn_ros.learn.bench.soak import REDUCED_POSE_GRAPH

if TYPE_CHECKING:
    from loopgnn_ros.learn.bench import BenchConfig
    from loopgnn_ros.learn.bench.live import LiveConfig

__all__ = ["LIVE_MODES", "LIVE_RATES", "QUICK_SIZES", "add_arguments", "run"]

_LOG = logging.getLogger(__name__)

#: map sizes of ``--quick`` (CI), with few frames and a short live run
QUICK_SIZES = (200, 1000)
_QUICK_BASE, _QUICK_QUERIES, _QUICK_EXACT_QUERIES, _QUICK_LIVE_FRAMES, _QUICK_LIVE_RUNS = 12, 6, 20, 10, 2
#: offered keyframe rates (kf/s) and node modes of the full live run
LIVE_RATES = (5.0, 10.0, 15.0, 20.0)
LIVE_MODES = ("pipelined", "sequential")


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--sizes must be comma-separated integers, got {text!r}") from exc
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--sizes must be positive, got {text!r}")
    return sizes


def _rates(text: str) -> tuple[float, ...]:
    try:
        rates = tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError as exc:
        message = f"--live-rates must be comma-separated numbers, got {text!r}"
        raise argparse.ArgumentTypeError(message) from exc
    if not rates or min(rates) <= 0:
        raise argparse.ArgumentTypeError(f"--live-rates must be positive, got {text!r}")
    return rates


def _modes(text: str) -> tuple[str, ...]:
    from loopgnn_ros.learn.bench.live import LiveMode

    modes = tuple(part.strip() for part in text.split(",") if part.strip())
    try:
        for mode in modes:
            LiveMode.parse(mode)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    if not modes:
        raise argparse.ArgumentTypeError("--live-modes needs at least one mode")
    return modes


def _add_extractor_arguments(parser: argparse.ArgumentParser, defaults: BenchConfig) -> None:
    """Add ``--extractor`` and ``--extractor-backend``."""
    parser.add_argument(
        "--extractor", default=defaults.extractor, help="local feature extractor (default %(default)s)"
    )
    parser.add_argument(
        "--extractor-backend",
        choices=BACKENDS,
        default=defaults.extractor_backend,
        help="runtime of the XFeat network (the detector's extractor_backend; default %(default)s)",
    )
    parser.add_argument(
        "--scorer-backend",
        choices=BACKENDS,
        default=defaults.scorer_backend,
        help="runtime of the clique network (the detector's scorer_backend; default %(default)s)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bench options to ``parser``."""
    from loopgnn_ros.learn.bench import BenchConfig

    defaults = BenchConfig()
    sizes = ",".join(str(n) for n in defaults.sizes)
    parser.add_argument("--quick", action="store_true", help="small sizes and a short live run (CI)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write all figures as JSON")
    parser.add_argument(
        "--sizes", type=_sizes, default=None, help=f"map sizes in keyframes (default {sizes})"
    )
    _add_extractor_arguments(parser, defaults)
    parser.add_argument("--scorer", default=defaults.scorer, help="clique scorer (default %(default)s)")
    parser.add_argument("--base-frames", type=int, default=None, help="distinct rendered map frames")
    parser.add_argument("--queries", type=int, default=None, help="query keyframes per map size")
    parser.add_argument(
        "--threads",
        type=int,
        default=defaults.num_threads,
        help="torch/BLAS threads (0 = library default)",
    )
    parser.add_argument(
        "--extractor-threads",
        type=int,
        default=defaults.extractor_threads,
        help="ONNX Runtime threads of XFeat's network, in the node too (default %(default)s)",
    )
    parser.add_argument(
        "--sequence-depth",
        type=int,
        default=defaults.sequence_depth,
        help="the detector's sequence.depth: follow loops confirmed for this many keyframes (0 = off)",
    )
    parser.add_argument(
        "--verification-threads",
        type=int,
        default=defaults.verification_threads,
        help="the detector's verification_threads: verify a keyframe's candidates on this many threads",
    )
    parser.add_argument(
        "--map-descriptor-dtype",
        choices=DESCRIPTOR_DTYPES,
        default=defaults.descriptor_dtype,
        help="precision of the map's local descriptors (the node's map_descriptor_dtype; "
        "default %(default)s)",
    )
    parser.add_argument(
        "--search",
        choices=SEARCHES,
        default=defaults.search,
        help="the detector's retrieval.search (default %(default)s; retrieval alone is also timed exact)",
    )
    parser.add_argument("--rerank", type=int, default=defaults.rerank, help="the detector's retrieval.rerank")
    parser.add_argument(
        "--raw-dtype",
        choices=RAW_DTYPES,
        default=defaults.raw_dtype,
        help="the detector's retrieval.raw_dtype",
    )
    parser.add_argument(
        "--pca-dim", type=int, default=defaults.pca_dim, help="the detector's retrieval.pca_dim"
    )
    _add_live_arguments(parser)
    parser.add_argument("--workdir", type=Path, default=None, help="where map files go (default: a temp dir)")
    parser.add_argument("--keep-maps", action="store_true", help="keep the map files in --workdir")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    _add_soak_arguments(parser)


def _add_soak_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--soak",
        type=int,
        default=0,
        metavar="N",
        help="instead: replay N keyframes with revisits through the live detector and pose graph and "
        "report the slopes of RSS, latency and queue depth (JSON key soak)",
    )
    parser.add_argument("--soak-image-size", type=int, default=128, help="image size of the soak run (px)")
    parser.add_argument("--soak-keypoints", type=int, default=256, help="keypoints per image of the soak run")
    parser.add_argument(
        "--soak-settle-s",
        type=float,
        default=600.0,
        help="how long the soak waits for the pose graph to catch up",
    )
    parser.add_argument(
        "--soak-pose-graph-param",
        action="append",
        default=None,
        metavar="NAME:=VALUE",
        help="a pose graph node parameter of the soak run (repeatable; replaces the default "
        f"{' '.join(REDUCED_POSE_GRAPH)}; 'none' for the node's own defaults)",
    )


def _add_live_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live", action=argparse.BooleanOptionalAction, default=True, help="run the live replay benchmark"
    )
    parser.add_argument(
        "--live-frames", type=int, default=None, help="keyframes of the live replay bag (default 300)"
    )
    parser.add_argument(
        "--live-rates",
        type=_rates,
        default=None,
        help="offered keyframe rates of the live run, kf/s "
        f"(default {','.join(f'{r:g}' for r in LIVE_RATES)}; --quick: adaptive)",
    )
    parser.add_argument(
        "--live-modes",
        type=_modes,
        default=None,
        help="detector modes run at every live rate, interleaved: pipelined | sequential, :N for N "
        "verification threads (without :N the detector's default) "
        f"(default {','.join(LIVE_MODES)}; the first gives live.sustained_kf_per_s)",
    )
    parser.add_argument(
        "--live-image-height",
        type=int,
        default=None,
        help="the node's image_height in the live runs (0 = from the camera's aspect ratio: the bag's "
        "512 x 272 frames at 512 x 288; default the node's own, 512)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print the tables with the targets, optionally write JSON; return the exit code."""
    from loopgnn_ros.learn.bench import BenchConfig, format_report, run_bench

    if args.soak:
        return _soak(args)
    defaults = BenchConfig()
    sizes = args.sizes or (QUICK_SIZES if args.quick else defaults.sizes)
    base_frames = args.base_frames or (_QUICK_BASE if args.quick else defaults.base_frames)
    queries = args.queries or (_QUICK_QUERIES if args.quick else defaults.queries)
    try:
        config = BenchConfig(
            sizes=tuple(sizes),
            extractor=args.extractor,
            extractor_backend=args.extractor_backend,
            scorer=args.scorer,
            scorer_backend=args.scorer_backend,
            base_frames=base_frames,
            queries=queries,
            num_threads=args.threads,
            extractor_threads=args.extractor_threads,
            sequence_depth=args.sequence_depth,
            verification_threads=args.verification_threads,
            descriptor_dtype=args.map_descriptor_dtype,
            search=args.search,
            rerank=args.rerank,
            raw_dtype=args.raw_dtype,
            pca_dim=args.pca_dim,
            workdir=args.workdir,
            keep_maps=args.keep_maps,
            progress=not args.no_progress,
            exact_retrieval_queries=_QUICK_EXACT_QUERIES if args.quick else defaults.exact_retrieval_queries,
        )
    except ValueError as exc:
        _LOG.error("%s", exc)
        return 2
    live = _live_config(args) if args.live else None
    results = run_bench(config, live)
    _report(format_report(results), results, args.json)
    return 0


def _live_config(args: argparse.Namespace) -> LiveConfig:
    from loopgnn_ros.learn.bench import LiveConfig
    from loopgnn_ros.learn.bench.live import LiveMode

    defaults = LiveConfig()
    quick = args.quick
    modes = args.live_modes or (LIVE_MODES[:1] if quick else LIVE_MODES)
    return LiveConfig(
        frames=args.live_frames or (_QUICK_LIVE_FRAMES if quick else defaults.frames),
        stride=1 if quick else defaults.stride,
        rates=args.live_rates or (() if quick else LIVE_RATES),
        modes=tuple(LiveMode.parse(mode) for mode in modes),
        max_runs=_QUICK_LIVE_RUNS if quick else defaults.max_runs,
        extractor_backend=args.extractor_backend,
        scorer_backend=args.scorer_backend,
        image_height=defaults.image_height if args.live_image_height is None else args.live_image_height,
        extractor_threads=args.extractor_threads,
    )


def _pose_graph_params(given: list[str] | None) -> tuple[str, ...]:
    if given is None:
        return REDUCED_POSE_GRAPH
    params = tuple(p for p in given if p != "none")
    for param in params:
        if ":=" not in param:
            raise ValueError(f"--soak-pose-graph-param {param!r}: expected NAME:=VALUE")
    return params


def _soak(args: argparse.Namespace) -> int:
    from loopgnn_ros.learn.bench.soak import SoakConfig, format_soak, run_soak

    try:
        config = SoakConfig(
            keyframes=args.soak,
            image_size=args.soak_image_size,
            max_keypoints=args.soak_keypoints,
            scorer=args.scorer,
            workdir=args.workdir,
            settle_timeout_s=args.soak_settle_s,
            pose_graph_params=_pose_graph_params(args.soak_pose_graph_param),
        )
    except ValueError as exc:
        _LOG.error("%s", exc)
        return 2
    result = run_soak(config)
    _report(format_soak(result), {"soak": result}, args.json)
    return 0


def _report(text: str, results: dict[str, object], json_path: Path | None) -> None:
    for line in text.splitlines():
        _LOG.info("%s", line)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(results, indent=2, sort_keys=False) + "\n")
        _LOG.info("wrote %s", json_path)
