"""``loopgnn extract``: extract the keyframes of a bag or folder into the keyframe cache."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

__all__ = ["add_arguments", "run"]

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the extract options to ``parser``."""
    parser.add_argument("input", type=Path, nargs="+", help="bags, keyframe folders or image folders")
    parser.add_argument("--out", type=Path, required=True, help="cache folder")
    parser.add_argument("--dataset", default=None, help="dataset config name or YAML (default: detect)")
    parser.add_argument("--loop-gt", type=Path, default=None, help="loop matrix of an image folder")
    parser.add_argument(
        "--keyframe-distance", type=float, default=None, help="metres between keyframes (default: dataset's)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Extract (or find cached) keyframes of every input; return the exit code."""
    from loopgnn_ros.data.labels import loop_pairs
    from loopgnn_ros.data.sources import SourceSpec, load_sequence

    if args.loop_gt is not None and len(args.input) != 1:
        _LOG.error("--loop-gt belongs to one image folder: give a single input")
        return 2
    for source in args.input:
        try:
            sequence = load_sequence(
                source,
                SourceSpec(args.dataset, args.loop_gt, args.keyframe_distance),
                cache_dir=args.out,
                progress=not args.no_progress,
            )
        except (FileNotFoundError, ValueError) as exc:
            _LOG.error("%s: %s", source, exc)
            return 1
        loops = "unknown"
        if sequence.gt_poses is not None or sequence.loop_gt is not None:
            loops = str(len(loop_pairs(sequence.labels())))
        _LOG.info(
            "%s: %d keyframes (%s) in %s; ground-truth loop pairs: %s",
            source,
            len(sequence),
            sequence.dataset or "no dataset",
            sequence.cache_path,
            loops,
        )
    return 0
