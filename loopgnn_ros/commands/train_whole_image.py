"""``loopgnn train --model calc|loopcnn``: train a whole-image baseline on the training images.

The inputs are those of every ``loopgnn train`` (bags, folders, ``--synthetic`` seeds); the keyframes are
read at the networks' input size (cached with ``--cache-dir``). ``--epochs``, ``--lr``, ``--batch-size``,
``--patience`` and ``--seed`` apply when given; left at LoopGNN's defaults, the model's own apply.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from loopgnn_ros.commands.sources import cache_dir_of, disable_progress_bars, source_spec

__all__ = ["run_whole_image"]

_LOG = logging.getLogger(__name__)
_SHARED_FLAGS = ("epochs", "lr", "batch_size", "patience", "seed")


def _image_sets(args: argparse.Namespace) -> tuple[list[Any], list[Any]]:
    """Return the training and validation image sets (inputs, then synthetic seeds)."""
    from loopgnn_ros.learn.image_sets import sequence_image_set, synthetic_image_set

    cache_dir = cache_dir_of(args)
    spec = source_spec(args)
    train = [sequence_image_set(p, spec, cache_dir=cache_dir) for p in args.inputs]
    val = [sequence_image_set(p, spec, cache_dir=cache_dir) for p in args.val]
    if args.synthetic:
        for split, seeds, target in (("train", args.train_seeds, train), ("val", args.val_seeds, val)):
            target.extend(
                synthetic_image_set(
                    args.synthetic,
                    seed,
                    split,
                    args.frames,
                    cache_dir=cache_dir,
                    aliasing=args.aliasing,
                    keyframe_distance_m=args.keyframe_distance,
                )
                for seed in seeds
            )
    return train, val


def _config(args: argparse.Namespace, default: Any) -> Any:
    """Return ``default`` with the shared flags the user changed from LoopGNN's defaults."""
    from loopgnn_ros.learn.train import TrainConfig

    loopgnn = TrainConfig()
    names = {f.name for f in fields(default)}
    changed = {
        flag: getattr(args, flag)
        for flag in _SHARED_FLAGS
        if flag in names and getattr(args, flag) != getattr(loopgnn, flag)
    }
    return replace(default, **changed)


def run_whole_image(args: argparse.Namespace) -> int:
    """Train ``args.model`` (``calc`` or ``loopcnn``), save its checkpoint; return the exit code."""
    import torch

    if args.no_progress:
        disable_progress_bars()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    train, val = _image_sets(args)
    if not train or not sum(len(s) for s in train):
        _LOG.error("no training images: give INPUT sequences or --synthetic DATASET")
        return 2
    _LOG.info(
        "training %s on %d keyframes of %d sequences; validating on %d keyframes",
        args.model,
        sum(len(s) for s in train),
        len(train),
        sum(len(s) for s in val),
    )
    if args.model == "calc":
        from loopgnn_ros.learn.whole_image.calc_train import CalcTrainConfig, train_calc

        describer: Any = train_calc(
            train, val, _config(args, CalcTrainConfig()), progress=not args.no_progress
        )
    else:
        from loopgnn_ros.learn.whole_image.loopcnn import LoopCnnTrainConfig
        from loopgnn_ros.learn.whole_image.loopcnn_train import train_loopcnn

        describer = train_loopcnn(
            train, val, _config(args, LoopCnnTrainConfig()), progress=not args.no_progress
        )
    if getattr(args, "command_line", None):  # set by the loopgnn command line
        describer.meta["command"] = args.command_line
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(describer.to_checkpoint(), out)
    meta = describer.meta
    _LOG.info(
        "saved %s to %s (%.0f KB): %s",
        args.model,
        out,
        out.stat().st_size / 1e3,
        ", ".join(f"{k} {v}" for k, v in meta.items() if isinstance(v, (int, float))),
    )
    return 0
