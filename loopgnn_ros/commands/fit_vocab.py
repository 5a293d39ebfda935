"""``loopgnn fit-vocab``: fit a VLAD vocabulary on the keyframes of training sequences.

Examples::

    loopgnn fit-vocab train.bag other_train_folder/ --extractor xfeat --out vocab.npz
    loopgnn fit-vocab --synthetic td2 --seeds 0 1 --frames 300 --out loopgnn_ros/weights/vlad_xfeat.npz
    loopgnn fit-vocab --bow --synthetic td2 --seeds 0 1 --frames 600 --stride 2 --out bow_orb.npz
    loopgnn fit-vocab --keep-centres loopgnn_ros/weights/vlad_xfeat.npz --synthetic td2 --seeds 0 1 2 3 \
        --frames 600 --stride 2 --pca-dim 256 --out loopgnn_ros/weights/vlad_xfeat.npz

A VLAD vocabulary is saved with the PCA of its fit frames' VLAD descriptors (``--pca-dim``, ``--whiten``),
the space ``retrieval.search`` flat / sq16 / hnsw searches. ``--keep-centres`` fits only the projection
and keeps the centres of an existing vocabulary (so maps, caches and checkpoints tied to them stay valid).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from loopgnn_ros.commands.sources import SourceError, add_seeds_argument, add_source_arguments, iter_sequences

__all__ = ["add_arguments", "iter_images", "run"]

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command line of ``loopgnn fit-vocab``."""
    add_source_arguments(
        parser,
        nargs="*",
        inputs_help="training sequences: bags, keyframe folders or image folders (*.png, *.jpg)",
        loop_gt=False,
    )
    parser.add_argument(
        "--bow",
        action="store_true",
        help="fit the ORB vocabulary tree of the bow baseline (k=10, L=3) instead of VLAD centres",
    )
    parser.add_argument("--out", type=Path, required=True, help="output vocabulary .npz")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    from loopgnn_ros.learn.vocabulary import VocabularyFit

    fit = VocabularyFit()  # the defaults `loopgnn train --per-sequence-vocabulary` fits with (and stride 2)
    parser.add_argument(
        "--clusters", type=int, default=fit.clusters, help="number of VLAD centres (default: %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=fit.seed, help="k-means seed (default: %(default)s)")
    parser.add_argument(
        "--max-descriptors",
        type=int,
        default=fit.max_descriptors,
        help="descriptors clustered at most (default: %(default)s)",
    )
    parser.add_argument("--stride", type=int, default=1, help="use every N-th keyframe (default: 1)")
    parser.add_argument("--batch-size", type=int, default=8, help="images per extraction batch (default: 8)")
    parser.add_argument(
        "--synthetic",
        default=None,
        metavar="DATASET",
        help="also fit on synthetic TRAIN-split frames of this dataset preset (td2, nclt)",
    )
    add_seeds_argument(parser, "--seeds", [0], "synthetic sequence seeds")
    parser.add_argument(
        "--frames", type=int, default=300, help="frames per synthetic sequence (default: 300)"
    )
    parser.add_argument(
        "--pca-dim",
        type=int,
        default=fit.pca_dim,
        help="PCA dimension stored with the vocabulary (0 = none; default %(default)s)",
    )
    parser.add_argument(
        "--whiten", action="store_true", help="whiten the PCA (divide by the component scale)"
    )
    parser.add_argument(
        "--keep-centres",
        type=Path,
        default=None,
        metavar="VOCAB",
        help="keep this vocabulary's centres and fit only its PCA on the inputs",
    )


def _synthetic_images(dataset: str, seeds: list[int], n_frames: int, stride: int) -> Iterator[np.ndarray]:
    """Yield prepared images of synthetic train-split sequences."""
    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.data.datasets import load_dataset_config
    from loopgnn_ros.data.synth import make_sequence

    config = load_dataset_config(dataset)
    for seed in seeds:
        sequence = make_sequence(config, seed=seed, n_frames=n_frames, split="train")
        for i, frame in enumerate(sequence.frames()):
            if i % stride == 0:
                yield prepare_image(
                    frame.image, config.prepare_width, config.prepare_height, valid_rows=config.valid_rows
                )


def iter_images(args: argparse.Namespace) -> Iterator[np.ndarray]:
    """Yield every training image the command line names.

    Raises:
        SourceError: if an input sequence cannot be read.
    """
    for path, sequence in iter_sequences(args):
        _LOG.info("%s: %d keyframes", path, len(sequence))
        for i in range(0, len(sequence), args.stride):
            yield sequence.image(i)
    if args.synthetic:
        yield from _synthetic_images(args.synthetic, args.seeds, args.frames, args.stride)


def run(args: argparse.Namespace) -> int:
    """Extract features from the inputs, fit the vocabulary and save it; return the exit code."""
    from tqdm import tqdm

    from loopgnn_ros.core.features import create_extractor

    if not args.inputs and not args.synthetic:
        _LOG.error("nothing to fit on: give INPUT sequences and/or --synthetic DATASET")
        return 2
    if args.stride < 1 or args.batch_size < 1:
        _LOG.error("--stride and --batch-size must be >= 1")
        return 2
    extractor_name = "orb" if args.bow else args.extractor  # the BoW tree is over ORB, whatever --extractor
    extractor = create_extractor(
        extractor_name,
        max_keypoints=args.max_keypoints,
        device=args.device,
        backend=args.extractor_backend if extractor_name == "xfeat" else "auto",
    )
    descriptors: list[np.ndarray] = []
    batch: list[np.ndarray] = []
    n_images = 0
    try:
        with tqdm(desc=f"{extractor.name} features", unit="img", disable=args.no_progress) as bar:
            for image in iter_images(args):
                batch.append(image)
                if len(batch) == args.batch_size:
                    descriptors.extend(f.descriptors for f in extractor.extract_batch(batch))
                    n_images += len(batch)
                    bar.update(len(batch))
                    batch = []
            if batch:
                descriptors.extend(f.descriptors for f in extractor.extract_batch(batch))
                n_images += len(batch)
                bar.update(len(batch))
    except SourceError as exc:
        _LOG.error("%s", exc)
        return 1
    if not descriptors:
        _LOG.error("the inputs hold no images")
        return 1
    if args.bow:
        from loopgnn_ros.learn.methods.bow import BowVocabulary

        tree = BowVocabulary.fit(descriptors, seed=args.seed, max_descriptors=args.max_descriptors)
        tree.save(args.out)
        n_descriptors = sum(len(d) for d in descriptors)
        _LOG.info(
            "wrote %s: %d-word BoW tree from %d images (%d descriptors)",
            args.out,
            tree.n_words,
            n_images,
            n_descriptors,
        )
        return 0
    vocabulary = _fit_vlad(args, extractor, descriptors)
    if vocabulary is None:
        return 2
    vocabulary.save(args.out)
    _LOG.info(
        "wrote %s: %d x %d %s centres from %d images (%d descriptors)",
        args.out,
        vocabulary.n_clusters,
        vocabulary.descriptor_dim,
        vocabulary.metric,
        n_images,
        sum(len(d) for d in descriptors),
    )
    return 0


def _fit_vlad(args: argparse.Namespace, extractor: Any, descriptors: list[np.ndarray]) -> Any:
    """Return the vocabulary (fitted, or ``--keep-centres``) with its PCA; None on a bad command line."""
    from loopgnn_ros.core.vlad import VladVocabulary
    from loopgnn_ros.learn.vocabulary import VocabularyFit, fit_vlad

    kept = None
    if args.keep_centres is not None:
        kept = VladVocabulary.load(args.keep_centres)
        if kept.extractor and kept.extractor != extractor.name:
            _LOG.error("%s was fitted on %s, not %s", args.keep_centres, kept.extractor, extractor.name)
            return None
    fit = VocabularyFit(
        clusters=args.clusters,
        seed=args.seed,
        max_descriptors=args.max_descriptors,
        stride=args.stride,
        pca_dim=args.pca_dim,
        whiten=args.whiten,
    )
    return fit_vlad(
        descriptors, metric=extractor.metric, extractor=extractor.name, fit=fit, keep_centres=kept
    )
