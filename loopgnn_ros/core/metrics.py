"""Loop-closure metrics: AP, MR (max recall at precision 1), PR curves, RPE and ATE.

Two views of the same scores:

* over the **scored** pairs (the paper's protocol): labels and scores of the retrieved pairs only;
* over **all ground-truth loops**: pass ``n_positives`` = the number of true loops of the sequence;
  positives that were never scored count as missed (they lower recall, never precision).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sklearn.metrics import average_precision_score

from loopgnn_ros.core.geometry import rotation_error_deg, translation_direction_error

__all__ = [
    "PrCurve",
    "average_precision",
    "max_recall_at_full_precision",
    "pr_curve",
    "precision_at_top",
    "rotation_errors_deg",
    "translation_direction_errors",
]

FloatArray = npt.NDArray[np.float64]


def _check(labels: npt.ArrayLike, scores: npt.ArrayLike) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    y = np.asarray(labels).astype(bool).reshape(-1)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if y.shape != s.shape:
        raise ValueError(f"labels and scores differ in length: {y.shape[0]} vs {s.shape[0]}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite (replace NaN/inf by a low score before scoring)")
    return y, s


def _positives(y: npt.NDArray[np.bool_], n_positives: int | None) -> int:
    scored = int(y.sum())
    if n_positives is None:
        return scored
    if n_positives < scored:
        raise ValueError(f"n_positives={n_positives} is less than the {scored} positives that were scored")
    return int(n_positives)


class PrCurve:
    """Precision and recall at every distinct score threshold, highest threshold first.

    At threshold ``t`` every pair with ``score >= t`` is predicted a loop, so tied scores enter together.

    Attributes:
        thresholds: ``[T]`` distinct scores, descending.
        precision: ``[T]`` precision at each threshold.
        recall: ``[T]`` recall at each threshold (denominator: ``n_positives``).
        true_positives: ``[T]`` int counts.
        false_positives: ``[T]`` int counts.
    """

    def __init__(self, labels: npt.ArrayLike, scores: npt.ArrayLike, n_positives: int | None = None) -> None:
        y, s = _check(labels, scores)
        n_pos = _positives(y, n_positives)
        order = np.argsort(-s, kind="stable")
        s_sorted, y_sorted = s[order], y[order]
        tp = np.cumsum(y_sorted)
        fp = np.cumsum(~y_sorted)
        # last index of every run of equal scores: the threshold includes the whole tie
        last = (
            np.r_[np.nonzero(np.diff(s_sorted))[0], s_sorted.size - 1] if s_sorted.size else np.array([], int)
        )
        self.thresholds: FloatArray = s_sorted[last]
        self.true_positives = tp[last].astype(np.int64)
        self.false_positives = fp[last].astype(np.int64)
        predicted = self.true_positives + self.false_positives
        self.precision: FloatArray = self.true_positives / np.maximum(predicted, 1)
        self.recall: FloatArray = (
            self.true_positives / n_pos if n_pos > 0 else np.zeros_like(self.precision, dtype=np.float64)
        )
        self.n_positives = n_pos


def pr_curve(labels: npt.ArrayLike, scores: npt.ArrayLike, n_positives: int | None = None) -> PrCurve:
    """Return the precision-recall curve of ``scores`` (ties handled as one threshold)."""
    return PrCurve(labels, scores, n_positives)


def average_precision(
    labels: npt.ArrayLike, scores: npt.ArrayLike, n_positives: int | None = None
) -> float | None:
    """Return the average precision (scikit-learn), or None when there is no positive.

    With ``n_positives`` (all ground-truth loops), recall is measured against all of them: the
    scored-pairs AP is scaled by the fraction of positives that were scored, which is exactly the
    step-wise area ``sum (R_n - R_{n-1}) P_n`` with the larger recall denominator.
    """
    y, s = _check(labels, scores)
    n_pos = _positives(y, n_positives)
    scored_pos = int(y.sum())
    if n_pos == 0:
        return None
    if scored_pos == 0:
        return 0.0
    ap = float(average_precision_score(y, s))
    return ap * scored_pos / n_pos


def max_recall_at_full_precision(
    labels: npt.ArrayLike, scores: npt.ArrayLike, n_positives: int | None = None
) -> float:
    """Return MR: the highest recall of a threshold that admits no false positive.

    A threshold ``t`` predicts every pair with ``score >= t``; pairs tied with a negative can
    therefore not be admitted without it. Returns NaN when there is no positive at all, 0.0 when the
    top-scored pair is already a false positive.
    """
    curve = PrCurve(labels, scores, n_positives)
    if curve.n_positives == 0:
        return float("nan")
    clean = curve.false_positives == 0
    if not np.any(clean):
        return 0.0
    return float(curve.recall[clean].max())


def precision_at_top(labels: npt.ArrayLike, scores: npt.ArrayLike, fraction: float) -> float:
    """Return the precision of the top ``fraction`` of pairs by score (at least one pair).

    Pairs tied with the last admitted score are admitted too (threshold semantics). NaN if empty.
    """
    y, s = _check(labels, scores)
    if s.size == 0:
        return float("nan")
    k = max(1, round(fraction * s.size))
    threshold = np.sort(s)[::-1][k - 1]
    chosen = s >= threshold
    return float(y[chosen].mean())


def _rotation(matrix: npt.ArrayLike) -> FloatArray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape not in ((3, 3), (4, 4)):
        raise ValueError(f"expected a 3x3 rotation or a 4x4 pose, got shape {m.shape}")
    return m[:3, :3]


def rotation_errors_deg(gt: Sequence[npt.ArrayLike], est: Sequence[npt.ArrayLike]) -> FloatArray:
    """Return the geodesic rotation error (RPE, degrees) of each estimated pose or rotation."""
    if len(gt) != len(est):
        raise ValueError(f"{len(gt)} ground-truth poses but {len(est)} estimates")
    return np.array(
        [rotation_error_deg(_rotation(a), _rotation(b)) for a, b in zip(gt, est, strict=True)],
        dtype=np.float64,
    )


def translation_direction_errors(gt: Sequence[npt.ArrayLike], est: Sequence[npt.ArrayLike]) -> FloatArray:
    """Return the scale-free translation error (ATE: L2 of unit vectors) of each estimate.

    Each item is a 4x4 pose or a 3-vector. NaN where a translation is zero (no direction).
    """
    if len(gt) != len(est):
        raise ValueError(f"{len(gt)} ground-truth poses but {len(est)} estimates")

    def vec(x: npt.ArrayLike) -> FloatArray:
        a = np.asarray(x, dtype=np.float64)
        return a[:3, 3] if a.shape == (4, 4) else a.reshape(3)

    return np.array(
        [translation_direction_error(vec(a), vec(b)) for a, b in zip(gt, est, strict=True)],
        dtype=np.float64,
    )
