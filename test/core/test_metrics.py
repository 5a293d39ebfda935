import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.metrics import (
    average_precision,
    max_recall_at_full_precision,
    pr_curve,
    precision_at_top,
    rotation_errors_deg,
    translation_direction_errors,
)

LABELS = [1, 0, 1, 0]
SCORES = [0.9, 0.8, 0.7, 0.1]


def test_ap_known_answer():
    # thresholds: 0.9 -> P 1, R .5; 0.8 -> P .5, R .5; 0.7 -> P 2/3, R 1; 0.1 -> P .5, R 1
    assert average_precision(LABELS, SCORES) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)


def test_ap_all_counts_unscored_positives_as_missed():
    # two more ground-truth loops that were never scored: recall halves at every threshold
    assert average_precision(LABELS, SCORES, n_positives=4) == pytest.approx((0.5 + 0.5 * 2 / 3) / 2)
    assert average_precision([0, 0], [0.3, 0.2], n_positives=3) == 0.0


def test_ap_none_without_positives():
    assert average_precision([0, 0, 0], [0.1, 0.2, 0.3]) is None
    assert math.isnan(max_recall_at_full_precision([0, 0], [0.1, 0.2]))


def test_mr_known_answer():
    assert max_recall_at_full_precision(LABELS, SCORES) == pytest.approx(0.5)
    assert max_recall_at_full_precision(LABELS, SCORES, n_positives=4) == pytest.approx(0.25)
    assert max_recall_at_full_precision([1, 1, 0, 1], [0.9, 0.8, 0.7, 0.6]) == pytest.approx(2 / 3)
    assert max_recall_at_full_precision([0, 1, 1], [0.9, 0.8, 0.7]) == 0.0


def test_mr_ties_with_a_negative_are_not_admitted():
    # the top positive is tied with a negative: any threshold admitting it admits the negative too
    assert max_recall_at_full_precision([1, 0, 1], [0.9, 0.9, 0.5]) == 0.0
    # ties among positives only are fine
    assert max_recall_at_full_precision([1, 1, 0, 1], [0.8, 0.8, 0.3, 0.3]) == pytest.approx(2 / 3)
    # sklearn agrees on ties for AP: 0.9 -> P .5 R .5; 0.5 -> P 2/3 R 1
    assert average_precision([1, 0, 1], [0.9, 0.9, 0.5]) == pytest.approx(0.25 + 0.5 * 2 / 3)


def test_pr_curve_thresholds_and_counts():
    curve = pr_curve([1, 0, 1, 1], [0.5, 0.5, 0.2, 0.9], n_positives=5)
    np.testing.assert_allclose(curve.thresholds, [0.9, 0.5, 0.2])
    np.testing.assert_array_equal(curve.true_positives, [1, 2, 3])
    np.testing.assert_array_equal(curve.false_positives, [0, 1, 1])
    np.testing.assert_allclose(curve.precision, [1.0, 2 / 3, 3 / 4])
    np.testing.assert_allclose(curve.recall, [0.2, 0.4, 0.6])


def test_input_validation():
    with pytest.raises(ValueError, match="differ in length"):
        average_precision([1, 0], [0.1])
    with pytest.raises(ValueError, match="n_positives"):
        max_recall_at_full_precision([1, 1], [0.1, 0.2], n_positives=1)
    with pytest.raises(ValueError, match="finite"):
        average_precision([1, 0], [np.nan, 0.1])


def test_precision_at_top():
    labels = [1, 0, 1, 0, 0, 0, 0, 0, 0, 0]
    scores = np.linspace(1.0, 0.1, 10)
    assert precision_at_top(labels, scores, 0.1) == 1.0
    assert precision_at_top(labels, scores, 0.2) == 0.5
    assert precision_at_top(labels, scores, 0.3) == pytest.approx(2 / 3)
    assert precision_at_top(labels, scores, 0.0) == 1.0  # at least one pair


def test_rotation_errors_deg():
    rz = Rotation.from_euler("z", 10, degrees=True).as_matrix()
    rx = Rotation.from_euler("x", -25, degrees=True).as_matrix()
    errs = rotation_errors_deg([np.eye(3), make_pose([1, 2, 3], rx)], [rz, make_pose([0, 0, 0], rx)])
    np.testing.assert_allclose(errs, [10.0, 0.0], atol=1e-9)
    # the error of R_est = R_gt R_delta is the angle of R_delta
    delta = Rotation.from_rotvec([0.0, 0.3, 0.4]).as_matrix()  # 0.5 rad
    assert rotation_errors_deg([rx], [rx @ delta])[0] == pytest.approx(np.degrees(0.5))


def test_translation_direction_errors():
    errs = translation_direction_errors(
        [make_pose([2, 0, 0]), [1, 0, 0], [0, 0, 3]], [make_pose([1, 0, 0]), [0, 1, 0], [0, 0, -1]]
    )
    np.testing.assert_allclose(errs, [0.0, math.sqrt(2), 2.0])
    assert math.isnan(translation_direction_errors([[0, 0, 0]], [[1, 0, 0]])[0])
    with pytest.raises(ValueError):
        translation_direction_errors([[1, 0, 0]], [])
