"""``loopgnn extract``: extract the keyframes of a bag or folder into the keyframe cache."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from loopgnn_ros.commands.sources import SourceError, add_source_arguments, iter_sequences

__all__ = ["add_arguments", "run"]

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the extract options to ``parser``."""
    add_source_arguments(parser, features=False)
    parser.add_argument("--out", type=Path, required=True, help="cache folder")
    parser.add_argument(
        "--keyframe-distance", type=float, default=None, help="metres between keyframes (default: dataset's)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Extract (or find cached) keyframes of every input; return the exit code."""
    from loopgnn_ros.data.labels import loop_pairs

    if args.loop_gt is not None and len(args.inputs) != 1:
        _LOG.error("--loop-gt belongs to one image folder: give a single input")
        return 2
    sequences = iter_sequences(
        args, cache_dir=args.out, keyframe_distance_m=args.keyframe_distance, progress=not args.no_progress
    )
    try:
        for source, sequence in sequences:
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
    except SourceError as exc:
        _LOG.error("%s: %s", exc.path, exc.cause)
        return 1
    return 0
