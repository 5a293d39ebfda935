"""``loopgnn train``: train LoopGNN (or Pair-NetVLAD with ``--depth 0``) on labelled sequences.

``--model calc`` or ``--model loopcnn`` trains a whole-image baseline on the same inputs instead
(``commands.train_whole_image``). Examples::

    loopgnn train --synthetic td2 --train-seeds 0 1 2 3 --val-seeds 10 --frames 600 --out loopgnn.pt
    loopgnn train train/*.bag --val val.bag --dataset td2 --out loopgnn.pt
    loopgnn train nclt/2012-01-22 nclt/2012-02-02 --same-world --val nclt/2012-02-12 --out nclt.pt
    loopgnn train --model calc --synthetic td2 --train-seeds 0 1 2 3 --val-seeds 100 --out calc.pt
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopgnn_ros.commands.sources import (
    add_cache_arguments,
    add_seeds_argument,
    add_source_arguments,
    cache_dir_of,
    disable_progress_bars,
    source_spec,
)
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.data.synth.replicas import ALIASING_LEVELS

if TYPE_CHECKING:
    from loopgnn_ros.core.features import Extractor
    from loopgnn_ros.core.model import LoopGNN, ModelConfig
    from loopgnn_ros.core.vlad import VladVocabulary
    from loopgnn_ros.learn.dataset import CliquePool, DescriptorCache
    from loopgnn_ros.learn.train import TrainConfig

__all__ = ["add_arguments", "run"]

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command line of ``loopgnn train``."""
    add_source_arguments(
        parser, nargs="*", inputs_help="training bags, keyframe folders or image folders", loop_gt=False
    )
    parser.add_argument(
        "--val", nargs="*", type=Path, default=[], metavar="INPUT", help="validation sequences"
    )
    parser.add_argument(
        "--same-world",
        action="store_true",
        help="all training inputs share one ground-truth frame (NCLT): inter-sequence loops between them",
    )
    parser.add_argument("--synthetic", default=None, metavar="DATASET", help="train on synthetic sequences")
    parser.add_argument(
        "--model",
        choices=("loopgnn", "calc", "loopcnn"),
        default="loopgnn",
        help="loopgnn (and pair-netvlad with --depth 0), or a whole-image baseline: calc, loopcnn "
        "(training flags left at their defaults take the model's own) (default: %(default)s)",
    )
    add_seeds_argument(parser, "--train-seeds", [0, 1], "synthetic train seeds")
    add_seeds_argument(parser, "--val-seeds", [100], "synthetic validation seeds")
    parser.add_argument(
        "--aliasing",
        choices=tuple(ALIASING_LEVELS),
        default=None,
        help="replica aliasing of the synthetic train and validation worlds (default: each split's)",
    )
    parser.add_argument(
        "--frames", type=int, default=600, help="frames per synthetic sequence (default: %(default)s)"
    )
    parser.add_argument(
        "--keyframe-distance",
        type=float,
        default=None,
        help="synthetic keyframe spacing (default: dataset's)",
    )
    parser.add_argument("--vocabulary", type=Path, default=None, help="VLAD vocabulary (default: shipped)")
    parser.add_argument(
        "--per-sequence-vocabulary",
        action="store_true",
        help="retrieve and build each training and validation sequence's cliques with a VLAD vocabulary "
        "fitted on its own keyframes (as `loopgnn fit-vocab --stride 2`; a world's sequences share one)",
    )
    parser.add_argument(
        "--own-vocabulary-probability",
        type=float,
        default=1.0,
        metavar="P",
        help="with --per-sequence-vocabulary, each training sequence gets its own vocabulary with "
        "probability P, else --vocabulary's; below 1 it validates on both (default: %(default)s)",
    )
    add_cache_arguments(parser, "descriptor")
    _add_clique_arguments(parser, RetrievalConfig())
    _add_model_arguments(parser)
    _add_optimiser_arguments(parser)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    parser.add_argument("--half", action="store_true", help="store the weights as float16 (half the size)")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _add_clique_arguments(parser: argparse.ArgumentParser, retrieval: RetrievalConfig) -> None:
    """Declare the clique size flags, defaulting to ``RetrievalConfig``'s (as evaluation and the node)."""
    parser.add_argument(
        "--retrieval-ratio",
        type=float,
        default=retrieval.retrieval_ratio,
        help="clique size as map fraction (default: %(default)s)",
    )
    parser.add_argument(
        "--min-neighbours",
        type=int,
        default=retrieval.min_neighbours,
        help="clique size floor (default: %(default)s, as evaluation)",
    )
    parser.add_argument(
        "--max-neighbours",
        type=int,
        default=retrieval.max_neighbours,
        help="clique size cap (default: %(default)s)",
    )
    parser.add_argument(
        "--exclude-recent",
        type=int,
        default=retrieval.exclude_recent,
        help="recent keyframes never retrieved (default: %(default)s)",
    )
    parser.add_argument("--intra-only", action="store_true", help="no inter-sequence cliques in training")


def _add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the architecture flags, defaulting to ``ModelConfig``'s."""
    from loopgnn_ros.core.model import ModelConfig

    model = ModelConfig()
    parser.add_argument(
        "--depth", type=int, default=model.depth, help="GAT layers; 0 = Pair-NetVLAD (default: %(default)s)"
    )
    parser.add_argument("--dropout", type=float, default=model.dropout, help="dropout (default: %(default)s)")
    parser.add_argument(
        "--no-appearance",
        action="store_true",
        help="GNN nodes start blank and learn from the clique's similarity structure only "
        "(generalises across worlds from few training sequences; the shipped loopgnn.pt)",
    )
    parser.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="fine-tune this checkpoint (its architecture; --depth/--dropout/--no-appearance are ignored)",
    )


def _add_optimiser_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the training-loop flags, defaulting to ``TrainConfig``'s."""
    from loopgnn_ros.learn.train import TrainConfig

    train = TrainConfig()
    parser.add_argument("--epochs", type=int, default=train.epochs, help="epochs (default: %(default)s)")
    parser.add_argument(
        "--lr", type=float, default=train.lr, help="Adam learning rate (default: %(default)s)"
    )
    parser.add_argument(
        "--weight-decay",
        type=float,
        default=train.weight_decay,
        help="Adam weight decay (default: %(default)s)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=train.batch_size, help="cliques per step (default: %(default)s)"
    )
    parser.add_argument(
        "--query-weight", type=float, default=train.query_weight, help="extra weight of query edges"
    )
    parser.add_argument(
        "--patience", type=int, default=train.patience, help="early-stopping patience in epochs"
    )
    parser.add_argument(
        "--train-keypoints",
        type=int,
        default=train.train_keypoints,
        help="keypoints sampled per node in training",
    )
    parser.add_argument(
        "--freeze-netvlad",
        action="store_true",
        help="keep NetVLAD at its vocabulary initialisation and cache its output (much faster on CPU)",
    )
    parser.add_argument("--seed", type=int, default=train.seed, help="random seed (default: %(default)s)")


def _sequence_caches(
    args: argparse.Namespace, extractor: Extractor
) -> tuple[list[DescriptorCache], list[DescriptorCache]]:
    """Return the descriptor caches of the training and validation sequences (inputs, then synthetic)."""
    from loopgnn_ros.learn.dataset import sequence_cache, synthetic_cache

    cache_dir = cache_dir_of(args)
    spec = source_spec(args)
    train, val = [], []
    for path in args.inputs:
        world = "shared" if args.same_world else None
        train.append(sequence_cache(path, extractor, spec, world=world, cache_dir=cache_dir))
    for path in args.val:
        val.append(sequence_cache(path, extractor, spec, cache_dir=cache_dir))
    if args.synthetic:
        spacing = args.keyframe_distance
        for split, seeds, target in (("train", args.train_seeds, train), ("val", args.val_seeds, val)):
            for seed in seeds:
                target.append(
                    synthetic_cache(
                        args.synthetic,
                        seed,
                        split,
                        args.frames,
                        extractor,
                        cache_dir=cache_dir,
                        keyframe_distance_m=spacing,
                        aliasing=args.aliasing,
                    )
                )
    return train, val


def _vocabulary(
    args: argparse.Namespace, extractor: Extractor, train: list[DescriptorCache]
) -> tuple[VladVocabulary, Path]:
    """Return the VLAD vocabulary and its path: the given or shipped one, else fitted on ``train``."""
    from loopgnn_ros.core.vlad import VladVocabulary, shipped_vocabulary_path

    vocab_path: Path = args.vocabulary or shipped_vocabulary_path(args.extractor)
    if vocab_path.is_file():
        return VladVocabulary.load(vocab_path), vocab_path
    _LOG.warning("no vocabulary at %s: fitting one on the training descriptors", vocab_path)
    metric = "cosine" if extractor.metric == "cosine" else extractor.metric
    vocabulary = VladVocabulary.fit(
        [c.descriptor_set(i) for c in train for i in range(len(c))],
        metric=metric,
        extractor=extractor.name,
    )
    vocabulary.save(vocab_path)
    return vocabulary, vocab_path


def _train_config(args: argparse.Namespace) -> TrainConfig:
    """Return the training-loop settings the flags ask for."""
    from loopgnn_ros.learn.train import TrainConfig

    return TrainConfig(
        epochs=args.epochs,
        lr=args.lr,
        weight_decay=args.weight_decay,
        batch_size=args.batch_size,
        query_weight=args.query_weight,
        patience=args.patience,
        seed=args.seed,
        train_keypoints=args.train_keypoints,
        freeze_netvlad=args.freeze_netvlad,
        device=args.device,
        per_sequence_vocabulary=args.per_sequence_vocabulary,
        own_vocabulary_probability=args.own_vocabulary_probability if args.per_sequence_vocabulary else 1.0,
    )


def _pools(
    args: argparse.Namespace,
    train: list[DescriptorCache],
    val: list[DescriptorCache],
    vocabulary: VladVocabulary,
    retrieval: RetrievalConfig,
) -> tuple[list[CliquePool], list[CliquePool], dict[str, Any]]:
    """Return the training and validation pools and, with ``--per-sequence-vocabulary``, their record.

    With own vocabularies drawn with probability below 1, every validation sequence is validated twice:
    with its own vocabulary and with ``vocabulary``.
    """
    from loopgnn_ros.learn.dataset import build_pools
    from loopgnn_ros.learn.vocabulary import OwnVocabularies

    inter = not args.intra_only
    if not args.per_sequence_vocabulary:
        return (
            build_pools(train, vocabulary, retrieval=retrieval, inter_sequence=inter),
            build_pools(val, vocabulary, retrieval=retrieval, inter_sequence=False),
            {},
        )
    p = args.own_vocabulary_probability
    cache_dir = cache_dir_of(args)
    own = OwnVocabularies(vocabulary, probability=p, seed=args.seed, cache_dir=cache_dir)
    own_val = OwnVocabularies(vocabulary, cache_dir=cache_dir)
    train_pools = build_pools(train, vocabulary, retrieval=retrieval, inter_sequence=inter, vocabulary_of=own)
    val_pools = build_pools(val, vocabulary, retrieval=retrieval, inter_sequence=False, vocabulary_of=own_val)
    if p < 1.0:
        val_pools += build_pools(val, vocabulary, retrieval=retrieval, inter_sequence=False)
    record = own.record()
    record["val_pools"] = dict(own_val.chosen)
    record["val_with_base_too"] = p < 1.0
    _LOG.info(
        "own vocabularies: %s", ", ".join(f"{k} {v}" for k, v in {**own.chosen, **own_val.chosen}.items())
    )
    return train_pools, val_pools, record


def _model(
    args: argparse.Namespace, vocabulary: VladVocabulary, extractor: Extractor
) -> tuple[LoopGNN, ModelConfig] | None:
    """Return the network to train (new, or the ``--init`` checkpoint's); None after logging an error."""
    from loopgnn_ros.core.model import LoopGNN, ModelConfig

    model_config = ModelConfig(
        descriptor_dim=vocabulary.descriptor_dim,
        n_clusters=vocabulary.n_clusters,
        depth=args.depth,
        dropout=args.dropout,
        appearance=not args.no_appearance,
    )
    if args.init is None:
        model = LoopGNN(model_config)
        model.encoder.netvlad.init_from_centers(vocabulary.centers)
        return model, model_config
    from loopgnn_ros.core.model.checkpoint import load_checkpoint

    try:
        model, info = load_checkpoint(args.init, device=args.device)
    except (OSError, ValueError) as exc:
        _LOG.error("cannot fine-tune %s: %s", args.init, exc)
        return None
    if info.extractor != extractor.name:
        _LOG.error("%s was trained on %s features, not %s", args.init, info.extractor, extractor.name)
        return None
    model = model.float()
    return model, model.config


def _extractor(args: argparse.Namespace) -> Any:
    """Return the extractor the flags ``--extractor``, ``--max-keypoints``, ``--device`` etc. ask for."""
    from loopgnn_ros.core.features import create_extractor

    return create_extractor(
        args.extractor, max_keypoints=args.max_keypoints, device=args.device, backend=args.extractor_backend
    )


def run(args: argparse.Namespace) -> int:
    """Build the training data, train, and save the checkpoint; return the exit code."""
    import torch

    from loopgnn_ros.core.model import save_checkpoint
    from loopgnn_ros.core.model.checkpoint import file_sha256
    from loopgnn_ros.learn.train import train_model

    if not args.inputs and not args.synthetic:
        _LOG.error("nothing to train on: give INPUT sequences or --synthetic DATASET")
        return 2
    if args.model != "loopgnn":
        return _run_whole_image(args)
    if not 0.0 <= args.own_vocabulary_probability <= 1.0:
        _LOG.error("--own-vocabulary-probability must be in [0, 1]")
        return 2
    if args.no_progress:
        disable_progress_bars()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    extractor = _extractor(args)
    train, val = _sequence_caches(args, extractor)
    vocabulary, vocab_path = _vocabulary(args, extractor, train)
    retrieval = RetrievalConfig(
        retrieval_ratio=args.retrieval_ratio,
        min_neighbours=args.min_neighbours,
        max_neighbours=args.max_neighbours,
        exclude_recent=args.exclude_recent,
    )
    train_pools, val_pools, vocabularies = _pools(args, train, val, vocabulary, retrieval)
    n_cliques = sum(len(p.cliques) for p in train_pools)
    _LOG.info(
        "training on %d keyframes (%d sequences, %d worlds), %d cliques; validating on %d keyframes",
        sum(len(c) for c in train),
        len(train),
        len(train_pools),
        n_cliques,
        sum(len(c) for c in val),
    )
    torch.manual_seed(args.seed)
    built = _model(args, vocabulary, extractor)
    if built is None:
        return 2
    model, model_config = built
    config = _train_config(args)
    result = train_model(model, train_pools, val_pools, config, progress=not args.no_progress)
    out = Path(args.out)
    meta = result.meta(config)
    meta.update(_training_record(args, retrieval, train, val))
    if vocabularies:
        meta["per_sequence_vocabulary"] = vocabularies
    save_checkpoint(
        out,
        model,
        extractor=extractor.name,
        vocabulary=vocab_path.name,
        vocabulary_sha256=file_sha256(vocab_path),
        meta=meta,
        half=args.half,
    )
    _export_beside(out)
    _LOG.info(
        "saved %s to %s: best epoch %d, val AP %.4f, val MR %.4f, %.0f s",
        model_config.name,
        out,
        result.best_epoch,
        result.best_ap,
        result.best_mr,
        result.wall_s,
    )
    return 0


def _export_beside(checkpoint: Path) -> None:
    """Write the checkpoint's ONNX clique network beside it (the detector's ``scorer_backend: auto``)."""
    from loopgnn_ros.commands.export_onnx import export_checkpoint

    try:
        export_checkpoint(checkpoint)
    except ImportError as exc:  # no onnx package: the scorer runs in torch
        _LOG.warning("no ONNX export of %s (%s): the detector scores its cliques in torch", checkpoint, exc)


def _run_whole_image(args: argparse.Namespace) -> int:
    from loopgnn_ros.commands.train_whole_image import run_whole_image

    return run_whole_image(args)


def _training_record(
    args: argparse.Namespace,
    retrieval: RetrievalConfig,
    train: list[DescriptorCache],
    val: list[DescriptorCache],
) -> dict[str, Any]:
    """Return what the checkpoint records of its training: the command, clique sizes, sequences, origin."""
    record: dict[str, Any] = {
        "retrieval": {
            "ratio": retrieval.retrieval_ratio,
            "min_neighbours": retrieval.min_neighbours,
            "max_neighbours": retrieval.max_neighbours,
            "exclude_recent": retrieval.exclude_recent,
        },
        "inter_sequence": not args.intra_only,
        "train_sequences": [c.name for c in train],
        "val_sequences": [c.name for c in val],
    }
    if args.init is not None:
        record["init_from"] = str(args.init)
    if getattr(args, "command_line", None):  # set by the loopgnn command line
        record["command"] = args.command_line
    return record
