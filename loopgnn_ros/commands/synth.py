"""``loopgnn synth``: render a synthetic TD2/NCLT-style sequence and write it as a bag."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from loopgnn_ros.data.bags import BAG_FORMATS
from loopgnn_ros.data.datasets import SYNTH_PRESETS
from loopgnn_ros.data.synth.replicas import ALIASING_LEVELS

if TYPE_CHECKING:
    from loopgnn_ros.data.synth.generator import SynthSequence

__all__ = ["DEFAULT_FRAMES", "add_arguments", "run"]

_LOG = logging.getLogger(__name__)
#: frames when neither --frames nor the generator gives a default: td2 about three laps of its
#: 160 m figure-8 at 4 m/s and 10 Hz; nclt about four laps of its 150 m route at 2 m/s and 5 Hz
DEFAULT_FRAMES = {"td2": 1200, "nclt": 1500}
_FALLBACK_FRAMES = 600


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the synth options to ``parser``."""
    parser.add_argument("--preset", choices=SYNTH_PRESETS, default="td2", help="dataset layout to imitate")
    parser.add_argument("--seed", type=int, default=0, help="world and trajectory seed")
    parser.add_argument("--frames", type=int, default=None, help="camera frames (default: the generator's)")
    parser.add_argument("--out", type=Path, required=True, help="bag path (.bag, .mcap, .db3 or a folder)")
    parser.add_argument("--split", choices=("train", "val", "test"), default="test", help="world split")
    parser.add_argument("--trajectory", default=None, help="trajectory name (default: the split's)")
    parser.add_argument(
        "--aliasing",
        choices=tuple(ALIASING_LEVELS),
        default=None,
        help="replica aliasing: exact copies of objects and motifs elsewhere and weak-texture stretches "
        "(default: the split's, see `loopgnn_ros.data.synth.generator.DEFAULT_ALIASING`)",
    )
    parser.add_argument(
        "--format", choices=BAG_FORMATS, default=None, help="bag format (default: the preset's)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _default_frames(generator: object, preset: str, split: str) -> int:
    """Return the generator's default frame count for a preset and split, if it declares one."""
    default = getattr(generator, "DEFAULT_FRAMES", None)
    if isinstance(default, int):
        return default
    if isinstance(default, dict):
        for key in ((preset, split), preset, split):
            value = default.get(key)
            if isinstance(value, int):
                return value
            if isinstance(value, dict) and isinstance(value.get(split), int):
                return int(value[split])
    return DEFAULT_FRAMES.get(preset, _FALLBACK_FRAMES)


def _warn_without_revisit(sequence: SynthSequence) -> None:
    """Warn when the sequence never revisits a place: it would hold no loop to detect or evaluate."""
    from loopgnn_ros.data.synth.revisit import first_revisit_frame, frames_for_first_revisit

    if first_revisit_frame(sequence) is not None:
        return
    needed = frames_for_first_revisit(sequence)
    hint = (
        f"the first revisit needs {needed} frames: pass --frames {needed} or more"
        if needed
        else ("no revisit within 100000 frames")
    )
    _LOG.warning(
        "%s: %d frames never revisit a place (no loop to detect or evaluate); %s",
        sequence.name,
        sequence.n_frames,
        hint,
    )


def run(args: argparse.Namespace) -> int:
    """Generate the bag and log where it went and what it holds; return the exit code."""
    from loopgnn_ros.data.synth import generator
    from loopgnn_ros.data.synth.bagwriter import RECENT_WINDOW, write_synth_bag

    frames = args.frames if args.frames is not None else _default_frames(generator, args.preset, args.split)
    if frames < 2:
        _LOG.error("--frames must be at least 2, got %d", frames)
        return 2
    out: Path = args.out
    if out.exists():
        _LOG.error("%s exists already: remove it or choose another --out", out)
        return 1
    sequence = generator.make_sequence(
        args.preset,
        seed=args.seed,
        n_frames=frames,
        split=args.split,
        trajectory=args.trajectory,
        aliasing=args.aliasing or generator.default_aliasing(args.preset, args.split),
    )
    _warn_without_revisit(sequence)
    report = write_synth_bag(sequence, out, progress=not args.no_progress, fmt=args.format)
    _LOG.info("wrote %s (%s)", report.path, report.format)
    _LOG.info(
        "%s (aliasing %s): %d frames over %.1f s; messages %s",
        sequence.name,
        sequence.aliasing,
        report.frames,
        report.duration_s,
        ", ".join(f"{topic}={count}" for topic, count in report.message_counts.items()),
    )
    _LOG.info(
        "keyframes every %.2f m: %d; ground-truth loop pairs (i<j): %d, with j-i >= %d: %d",
        sequence.dataset.keyframe_distance_m,
        report.keyframes,
        report.loop_pairs,
        RECENT_WINDOW,
        report.loop_pairs_outside_window,
    )
    _LOG.info("generation speed: %.1f frames/s end to end (%.1f s)", report.frames_per_s, report.elapsed_s)
    return 0
