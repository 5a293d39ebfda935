"""The evaluation protocol: run methods on sequences and measure AP, MR, RPE and ATE.

Per sequence the local features and VLAD descriptors are computed once and shared by every method
(:class:`~loopgnn_ros.learn.methods.sequence_data.SequenceData`). Metrics come both over the scored pairs
(the paper's protocol: ``ap``, ``mr``) and over all ground-truth loops outside the recent window
(``ap_all``, ``mr_all``: unscored loops count as missed). RPE/ATE are averaged over the verified pairs
that are ground-truth loops, comparing the estimated ``T_query_match`` with the ground-truth relative
camera pose. Rows that verify also report the detector node's operating point (``closures``,
``closures_true``, ``closures_false``, ``closure_precision``, ``closure_recall``, ``closure_recall_all``):
the pairs the node's accept rule turns into published loop closures, not a ranking.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core import metrics
from loopgnn_ros.core.geometry import camera_relative_pose
from loopgnn_ros.learn.methods.protocol import Method
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import MethodUnavailableError, SequenceData, SequenceLike
from loopgnn_ros.learn.methods.settings import EvalSettings

__all__ = [
    "CLOSURE_KEYS",
    "METRIC_KEYS",
    "EvaluationResult",
    "MethodRun",
    "SequenceResult",
    "closure_metrics",
    "evaluate",
    "evaluate_sequence",
    "mean_metrics",
    "pair_metrics",
    "sequence_labels",
]

_LOG = logging.getLogger(__name__)

#: the detector node's operating point, None for rows that do not verify (see :func:`closure_metrics`)
CLOSURE_KEYS = (
    "closures",
    "closures_true",
    "closures_false",
    "closure_precision",
    "closure_recall",
    "closure_recall_all",
)
#: keys of every method's metrics, in JSON and table order
METRIC_KEYS = (
    *("ap", "mr", "ap_all", "mr_all", "pairs_scored", "pairs_verified"),
    *CLOSURE_KEYS,
    *("rpe_deg", "ate", "seconds"),
)

Metrics = dict[str, float | int | None]


def _num(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def sequence_labels(sequence: SequenceLike) -> npt.NDArray[np.bool_]:
    """Return the ``[N x N]`` ground-truth loops of a sequence (given matrix, else from the poses).

    Raises:
        ValueError: if the sequence has no ground truth.
    """
    if sequence.loop_gt is not None:
        return np.asarray(sequence.loop_gt, dtype=bool)
    if sequence.gt_poses is None:
        raise ValueError(
            f"sequence {sequence.name!r} has no ground truth: give a bag with ground-truth poses, "
            "a keyframe folder with poses, or an image folder with --loop-gt"
        )
    from loopgnn_ros.data.labels import loop_label_matrix

    return np.asarray(loop_label_matrix(sequence.gt_poses), dtype=bool)


@dataclass
class MethodRun:
    """One method on one sequence: its pairs, their labels and the metrics."""

    name: str
    pairs: PairScores
    labels: npt.NDArray[np.bool_]
    n_positives: int
    metrics: Metrics


def closure_metrics(pairs: PairScores, labels: npt.NDArray[np.bool_], n_positives: int) -> Metrics:
    """Return the node's operating point: the pairs it accepts as closures, true / false, precision, recall.

    ``pairs.accepted`` is the node's accept rule applied to each pair; ``labels`` are the pairs' ground
    truth (the labels AP uses). ``closure_recall`` is over the scored pairs' loops, ``closure_recall_all``
    over every ground-truth loop outside the recent window (``n_positives``, as for ``ap_all``). Every
    key is None when the pairs carry no accept mask; a ratio is None when its denominator is 0.
    """
    if pairs.accepted is None:
        return dict.fromkeys(CLOSURE_KEYS)
    accepted = np.asarray(pairs.accepted, dtype=bool)
    closures = int(accepted.sum())
    true = int(np.count_nonzero(accepted & labels))
    scored_positives = int(np.count_nonzero(labels))
    return {
        "closures": closures,
        "closures_true": true,
        "closures_false": closures - true,
        "closure_precision": true / closures if closures else None,
        "closure_recall": true / scored_positives if scored_positives else None,
        "closure_recall_all": true / n_positives if n_positives else None,
    }


def pair_metrics(data: SequenceData, pairs: PairScores, *, verifies: bool) -> MethodRun:
    """Compute every metric of a method's scored pairs on one sequence (closure keys for verifying rows)."""
    labels = data.labels[pairs.query, pairs.match] if len(pairs) else np.zeros(0, dtype=bool)
    positives = data.positive_pairs()
    positives.update(k for k, y in zip(pairs.keys(), labels.tolist(), strict=True) if y)
    n_pos = len(positives)
    scores = pairs.score
    rpe = ate = None
    gt = data.sequence.gt_poses
    if verifies and gt is not None:
        est, ref = [], []
        for idx, T in pairs.poses.items():
            if labels[idx]:
                q, m = int(pairs.query[idx]), int(pairs.match[idx])
                ref.append(camera_relative_pose(gt[q], gt[m], data.sequence.body_t_camera))
                est.append(T)
        if est:
            rot = metrics.rotation_errors_deg(ref, est)
            trans = metrics.translation_direction_errors(ref, est)
            rpe = _num(float(np.nanmean(rot))) if np.any(np.isfinite(rot)) else None
            ate = _num(float(np.nanmean(trans))) if np.any(np.isfinite(trans)) else None
    result: Metrics = {
        "ap": _num(metrics.average_precision(labels, scores)),
        "mr": _num(metrics.max_recall_at_full_precision(labels, scores)),
        "ap_all": _num(metrics.average_precision(labels, scores, n_positives=n_pos)),
        "mr_all": _num(metrics.max_recall_at_full_precision(labels, scores, n_positives=n_pos)),
        "pairs_scored": len(pairs),
        "pairs_verified": int(pairs.verified.sum()),
        **(closure_metrics(pairs, labels, n_pos) if verifies else dict.fromkeys(CLOSURE_KEYS)),
        "rpe_deg": rpe,
        "ate": ate,
        "seconds": float(pairs.seconds),
    }
    return MethodRun(
        name="", pairs=pairs, labels=np.asarray(labels, dtype=bool), n_positives=n_pos, metrics=result
    )


@dataclass
class SequenceResult:
    """All methods on one sequence."""

    name: str
    n_keyframes: int
    n_loops: int
    runs: dict[str, MethodRun] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    extraction_seconds: float = 0.0
    data: SequenceData | None = field(default=None, repr=False)


def evaluate_sequence(
    sequence: SequenceLike,
    methods: Sequence[Method],
    settings: EvalSettings,
    *,
    keep_data: bool = False,
) -> SequenceResult:
    """Run ``methods`` on one sequence; a method that cannot run is skipped with its reason.

    Args:
        sequence: the keyframes with ground truth.
        methods: the rows to evaluate (see :func:`loopgnn_ros.learn.methods.create_method`).
        settings: protocol, retrieval, verification and paths.
        keep_data: keep the shared :class:`SequenceData` on the result (experiments reuse it).
    """
    data = SequenceData(sequence, settings, sequence_labels(sequence))
    result = SequenceResult(sequence.name, len(sequence), len(data.positive_pairs()))
    for method in methods:
        tic = time.perf_counter()
        try:
            pairs = method.run(data)
        except MethodUnavailableError as exc:
            _LOG.error("%s: skipping %s: %s", sequence.name, method.name, exc)
            result.skipped[method.name] = str(exc)
            continue
        finally:
            data.save_verifications()
        run = pair_metrics(data, pairs, verifies=method.verifies)
        run.name = method.name
        result.runs[method.name] = run
        _LOG.info(
            "%s: %s AP %s MR %s over %d pairs (%.1f s)",
            sequence.name,
            method.name,
            _pct(run.metrics["ap"]),
            _pct(run.metrics["mr"]),
            len(pairs),
            time.perf_counter() - tic,
        )
    result.extraction_seconds = data.extraction_seconds
    if keep_data:
        result.data = data
    return result


def _pct(value: Any) -> str:
    return "-" if value is None else f"{100 * float(value):.2f}%"


def mean_metrics(rows: Iterable[Metrics]) -> Metrics:
    """Return the per-key mean of several sequences' metrics (None where no sequence has a value)."""
    rows = list(rows)
    out: Metrics = {}
    for key in METRIC_KEYS:
        values = [float(r[key]) for r in rows if r.get(key) is not None]  # type: ignore[arg-type]
        out[key] = float(np.mean(values)) if values else None
    return out


@dataclass
class EvaluationResult:
    """Every sequence's results and the means over sequences."""

    sequences: list[SequenceResult]
    extra: dict[str, Any] = field(default_factory=dict)

    def method_names(self) -> list[str]:
        """Return the evaluated method names in first-seen order."""
        names: list[str] = []
        for seq in self.sequences:
            names.extend(n for n in seq.runs if n not in names)
        return names

    def mean(self) -> dict[str, Metrics]:
        """Return the mean metrics of every method over the sequences it ran on."""
        return {
            name: mean_metrics(seq.runs[name].metrics for seq in self.sequences if name in seq.runs)
            for name in self.method_names()
        }

    def to_json(self) -> dict[str, Any]:
        """Return ``{"sequences": {NAME: {METHOD: metrics}}, "mean": {METHOD: metrics}}`` (+ extras)."""
        out: dict[str, Any] = {
            "sequences": {
                seq.name: {
                    name: {**dict.fromkeys(METRIC_KEYS), **run.metrics} for name, run in seq.runs.items()
                }
                for seq in self.sequences
            },
            "mean": self.mean(),
        }
        skipped = {seq.name: seq.skipped for seq in self.sequences if seq.skipped}
        if skipped:
            out["skipped"] = skipped
        out.update(self.extra)
        return out


def evaluate(
    sequences: Iterable[SequenceLike], methods: Sequence[Method], settings: EvalSettings
) -> EvaluationResult:
    """Run ``methods`` on every sequence (one at a time, so only one is held in memory)."""
    return EvaluationResult([evaluate_sequence(seq, methods, settings) for seq in sequences])
