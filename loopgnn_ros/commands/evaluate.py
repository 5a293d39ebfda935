"""``loopgnn evaluate``: Table I rows, the neighbourhood / extractor ablations and the efficiency figure."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopgnn_ros.commands.evaluate_flags import add_verification_arguments
from loopgnn_ros.commands.sources import (
    SourceError,
    add_cache_arguments,
    add_source_arguments,
    cache_dir_of,
    iter_sequences,
)
from loopgnn_ros.core.index import RAW_DTYPES, SEARCHES, RetrievalConfig
from loopgnn_ros.core.loop_rule import LoopRule
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.verify import VerificationConfig

if TYPE_CHECKING:
    from loopgnn_ros.data.sequence import KeyframeSequence
    from loopgnn_ros.learn.evaluate import SequenceResult
    from loopgnn_ros.learn.methods import Method
    from loopgnn_ros.learn.methods.settings import EvalSettings

__all__ = ["add_arguments", "run"]

_LOG = logging.getLogger(__name__)

DEFAULT_METHODS = "vlad,bow,xfeat-ransac"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command line of ``loopgnn evaluate``."""
    from loopgnn_ros.learn.methods.settings import PROTOCOLS, EvalSettings

    defaults = EvalSettings()
    add_source_arguments(
        parser, inputs_help="bag with ground truth, keyframe folder, or image folder (with --loop-gt)"
    )
    parser.add_argument(
        "--methods",
        default=None,
        help="comma-separated rows: vlad, bow, calc, pair-netvlad, loopcnn, loopgnn, xfeat-ransac, "
        f"loopgnn-ransac (default {DEFAULT_METHODS}; with --experiment: its rows)",
    )
    parser.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default=defaults.protocol,
        help="online: each keyframe queries its past (as the node); "
        "paper: each keyframe queries all others, edge scores averaged over cliques",
    )
    _add_retrieval_arguments(parser, defaults.retrieval)
    _add_weights_arguments(parser)
    add_verification_arguments(parser, defaults)
    parser.add_argument(
        "--experiment",
        choices=("efficiency", "neighbourhood", "extractor"),
        default=None,
        help="efficiency: AP vs verified pairs; neighbourhood: 0.5/1/1.5%% for loopgnn "
        "(clique floor scaled alike); extractor: pair-netvlad and loopgnn per extractor",
    )
    parser.add_argument(
        "--adapt-vocabulary",
        type=int,
        default=0,
        metavar="N",
        help="refit the VLAD vocabulary on the sequence's own keyframes once N are in the map, as the "
        "node's vocabulary.adapt_after does (paper protocol: fitted on the first N keyframes); 0 = never",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results JSON here")
    parser.add_argument(
        "--plots", type=Path, default=None, help="write PR-curve PNGs (one per sequence) here"
    )
    add_cache_arguments(parser, "keyframe and feature")
    parser.add_argument(
        "--no-fit",
        action="store_true",
        help="fail a row instead of fitting a missing vocabulary on the evaluated frames",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument(
        "--allow-empty",
        action="store_true",
        help="evaluate inputs without ground-truth loops too (AP/MR undefined; exit 0, no plots for them)",
    )


def _add_retrieval_arguments(parser: argparse.ArgumentParser, retrieval: RetrievalConfig) -> None:
    """Declare the VLAD neighbourhood flags, defaulting to ``RetrievalConfig``'s."""
    parser.add_argument(
        "--retrieval-ratio",
        type=float,
        default=None,
        help="VLAD neighbourhood as a fraction of the map "
        f"(default: the dataset's, else {retrieval.retrieval_ratio:g})",
    )
    parser.add_argument(
        "--neighbours",
        type=int,
        default=retrieval.max_neighbours,
        help="cap on the neighbours per query (default %(default)s)",
    )
    parser.add_argument(
        "--min-neighbours",
        type=int,
        default=retrieval.min_neighbours,
        help="floor on the neighbours per query (default %(default)s: our sequences are 10-20x shorter than "
        "TD2's; the shipped LoopGNN is trained with this clique size)",
    )
    parser.add_argument(
        "--exclude-recent",
        type=int,
        default=retrieval.exclude_recent,
        help="keyframes either side of a query that are never candidates (default %(default)s)",
    )
    parser.add_argument(
        "--search",
        choices=SEARCHES,
        default=retrieval.search,
        help="exact raw-VLAD search, or faiss in the vocabulary's PCA space (default %(default)s)",
    )
    parser.add_argument(
        "--rerank",
        type=int,
        default=retrieval.rerank,
        help="PCA shortlist re-ranked by the exact raw cosine (0 = rank by PCA cosine; default %(default)s)",
    )
    parser.add_argument(
        "--raw-dtype",
        choices=RAW_DTYPES,
        default=retrieval.raw_dtype,
        help="precision of the raw VLAD rows the detector keeps (float16 needs a PCA search)",
    )


def _add_weights_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the vocabulary and checkpoint flags (default: the shipped weights)."""
    parser.add_argument(
        "--vocabulary",
        type=Path,
        default=None,
        help="VLAD vocabulary (.npz); default: the shipped one of --extractor",
    )
    parser.add_argument(
        "--bow-vocabulary",
        type=Path,
        default=None,
        help="BoW vocabulary tree (.npz); default: shipped, else fitted on the inputs",
    )
    parser.add_argument("--checkpoint", type=Path, default=None, help="loopgnn checkpoint (default: shipped)")
    parser.add_argument(
        "--pair-checkpoint", type=Path, default=None, help="pair-netvlad checkpoint (default: shipped)"
    )
    for model in ("calc", "loopcnn"):
        parser.add_argument(
            f"--{model}-checkpoint",
            type=Path,
            default=None,
            help=f"{model} checkpoint (`loopgnn train --model {model}`; default: shipped)",
        )
    parser.add_argument(
        "--weights-dir",
        type=Path,
        default=None,
        help="folder searched before the shipped weights for vlad_<extractor>.npz and "
        "<model>_<extractor>.pt (the extractor ablation's checkpoints)",
    )


def _settings(args: argparse.Namespace) -> EvalSettings:
    from loopgnn_ros.learn.methods.settings import EvalSettings

    if args.weights_dir is not None and not args.weights_dir.is_dir():
        raise ValueError(f"--weights-dir {args.weights_dir} is not a folder")
    checkpoints = tuple(
        (name, path)
        for name, path in (
            ("loopgnn", args.checkpoint),
            ("pair-netvlad", args.pair_checkpoint),
            ("calc", args.calc_checkpoint),
            ("loopcnn", args.loopcnn_checkpoint),
        )
        if path is not None
    )
    return EvalSettings(
        protocol=args.protocol,
        adapt_vocabulary=args.adapt_vocabulary,
        retrieval=RetrievalConfig(
            retrieval_ratio=args.retrieval_ratio or RetrievalConfig().retrieval_ratio,
            min_neighbours=args.min_neighbours,
            max_neighbours=args.neighbours,
            exclude_recent=args.exclude_recent,
            search=args.search,
            rerank=args.rerank,
            raw_dtype=args.raw_dtype,
        ),
        extractor=args.extractor,
        extractor_backend=args.extractor_backend,
        max_keypoints=args.max_keypoints,
        vocabulary=args.vocabulary,
        bow_vocabulary=args.bow_vocabulary,
        checkpoints=checkpoints,
        weights_dir=args.weights_dir,
        ransac_fraction=args.ransac_fraction,
        ransac_threshold=args.ransac_threshold,
        ransac_budget=args.ransac_budget,
        ransac_running_budget=args.ransac_running_budget,
        rule=LoopRule(
            score_threshold=args.score_threshold,
            max_verifications=args.max_verifications,
            stop_after_accepted=args.stop_after_accepted,
            verified_score=args.verified_score,
            gnn_weight=args.gnn_weight,
            min_verified_score=args.min_verified_score,
            max_rotation_deg=args.max_rotation_deg,
            score_quantile=args.score_quantile,
        ),
        sequence=SequenceGuideConfig(
            args.sequence_depth,
            args.sequence_width,
            args.sequence_min_inlier_ratio,
            args.sequence_rank_width,
            args.sequence_rank_step,
        ),
        verification=VerificationConfig(
            max_keypoints=args.verify_keypoints, ratio_iterations=args.verify_ratio_iterations
        ),
        verification_threads=args.verification_threads,
        allow_fit=not args.no_fit and args.experiment != "extractor",
        device=args.device,
        progress=not args.no_progress,
        cache_dir=cache_dir_of(args),
    )


def _dataset_ratio(name: str | None) -> float | None:
    if not name:
        return None
    from loopgnn_ros.data.datasets import load_dataset_config

    try:
        return load_dataset_config(name).retrieval_ratio
    except (FileNotFoundError, ValueError):
        return None


def run(args: argparse.Namespace) -> int:
    """Evaluate the methods on every input; print the table, write JSON and plots."""
    from loopgnn_ros.learn import report
    from loopgnn_ros.learn.evaluate import EvaluationResult
    from loopgnn_ros.learn.experiments import experiment_methods
    from loopgnn_ros.learn.methods import create_method

    try:
        methods: list[Method] = experiment_methods(args.experiment) if args.experiment else []
        if args.methods or not args.experiment:
            names = [m.strip() for m in (args.methods or DEFAULT_METHODS).split(",") if m.strip()]
            methods += [create_method(n) for n in names if n not in {m.name for m in methods}]
        base = _settings(args)
    except ValueError as exc:
        sys.stderr.write(f"loopgnn evaluate: {exc}\n")
        return 2
    results: list[SequenceResult] = []
    extra: dict[str, dict[str, object]] = {}
    seen: set[str] = set()
    try:
        cache = base.cache_dir
        for path, sequence in iter_sequences(args, cache_dir=cache, progress=not args.no_progress):
            loops = _ground_truth_loops(sequence, base.retrieval.exclude_recent)
            if loops == 0:
                sys.stderr.write(_no_loops_text(path, base.retrieval.exclude_recent, args.allow_empty))
                if not args.allow_empty:
                    return 1
            if sequence.name in seen:  # two inputs of the same name must not collide in the JSON
                sequence.name = f"{sequence.name}_{len(seen)}"
            seen.add(sequence.name)
            results.append(_evaluate_input(args, sequence, methods, base, extra, plots=loops > 0))
    except SourceError as exc:
        sys.stderr.write(f"loopgnn evaluate: {exc}\n")
        return 2
    evaluation = EvaluationResult(results, extra)
    sys.stdout.write(report.format_table(evaluation))
    if args.json:
        report.write_json(evaluation, args.json)
        sys.stdout.write(f"results: {args.json}\n")
    if args.plots:
        sys.stdout.write(f"PR curves: {args.plots}\n")
    return 0 if any(r.runs for r in results) else 1


def _no_loops_text(path: Path, exclude_recent: int, allow_empty: bool) -> str:
    """Return the message for an input without ground-truth loops."""
    return (
        f"loopgnn evaluate: no ground-truth loops in {path}: AP/MR undefined (no revisit beyond the "
        f"{exclude_recent} most recent keyframes; `loopgnn synth` says how many frames a revisit needs)"
        + ("\n" if allow_empty else "; pass --allow-empty to evaluate it anyway\n")
    )


def _ground_truth_loops(sequence: KeyframeSequence, exclude_recent: int) -> int:
    """Return the ground-truth loop pairs of a sequence outside the recent-keyframe window."""
    from loopgnn_ros.data.labels import loop_pairs

    try:
        labels = sequence.labels()
    except ValueError:
        return -1  # no ground truth at all: the evaluation itself says so
    return len(loop_pairs(labels, min_separation=max(1, exclude_recent)))


def _evaluate_input(
    args: argparse.Namespace,
    sequence: KeyframeSequence,
    methods: list[Method],
    base: EvalSettings,
    extra: dict[str, dict[str, object]],
    *,
    plots: bool = True,
) -> SequenceResult:
    """Evaluate one input sequence (its dataset's retrieval ratio); add its efficiency curve to ``extra``.

    ``plots=False`` writes no figure for it (a sequence without loops has no PR curve to draw).
    """
    from loopgnn_ros.learn import report
    from loopgnn_ros.learn.evaluate import evaluate_sequence
    from loopgnn_ros.learn.experiments import efficiency_curve

    ratio = (
        args.retrieval_ratio
        or _dataset_ratio(args.dataset or getattr(sequence, "dataset", None))
        or RetrievalConfig().retrieval_ratio
    )
    settings = dataclasses.replace(base, retrieval=dataclasses.replace(base.retrieval, retrieval_ratio=ratio))
    result = evaluate_sequence(sequence, methods, settings, keep_data=args.experiment == "efficiency")
    if args.experiment == "efficiency" and result.data is not None and plots:
        if "loopgnn" in result.skipped:
            sys.stderr.write(f"efficiency: skipped on {sequence.name}: {result.skipped['loopgnn']}\n")
        else:
            curve = efficiency_curve(result.data)
            extra.setdefault("efficiency", {})[sequence.name] = curve
            folder = args.plots or (args.json.parent if args.json else Path("."))
            png = report.plot_efficiency(
                sequence.name,
                {_curve_label(k, curve): v for k, v in curve.items() if k != "xfeat-ransac"},
                curve["xfeat-ransac"],
                folder / f"efficiency_{sequence.name}.png",
            )
            sys.stdout.write(_efficiency_text(sequence.name, curve) + f"  plot: {png}\n")
    result.data = None
    if args.plots and plots:
        report.plot_pr_curves(result, args.plots)
    return result


def _curve_label(key: str, curve: dict[str, Any]) -> str:
    """Name the guided curve as such when the paper's top-N-only curve is drawn beside it."""
    from loopgnn_ros.learn.experiments import TOP_N_ONLY

    return f"{key} (top-N + following loops)" if key == "loopgnn-ransac" and TOP_N_ONLY in curve else key


def _efficiency_text(name: str, curve: dict[str, Any]) -> str:
    def pct(value: object) -> str:
        return "-" if value is None else f"{100 * float(value):.2f}%"  # type: ignore[arg-type]

    lines = [f"efficiency on {name}: AP / MR of loopgnn-ransac verifying its top-N pairs"]
    for key, points in curve.items():
        if key == "xfeat-ransac":
            continue
        lines.append(f"  {_curve_label(key, curve)}:")
        for point in points:
            lines.append(
                f"    top {point['top_n']:>7}  verified {point['pairs_verified']:>7}  "
                f"AP {pct(point['ap'])}  MR {pct(point.get('mr'))}"
            )
    ref = curve.get("xfeat-ransac")
    if isinstance(ref, dict) and ref.get("ap") is not None:
        lines.append(
            f"  xfeat-ransac verified {ref['pairs_verified']:>7}  "
            f"AP {pct(ref['ap'])}  MR {pct(ref.get('mr'))}"
        )
    return "\n".join(lines) + "\n"
