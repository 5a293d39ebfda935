import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.data.labels import (
    inter_sequence_labels,
    is_loop,
    loop_label_matrix,
    loop_pairs,
    relative_distances,
)


def _yaw(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_thresholds_known_answers() -> None:
    base = make_pose([10.0, 5.0, 0.0], _yaw(40.0))
    assert is_loop(base, make_pose([13.9, 5.0, 0.0], _yaw(40.0)))
    assert not is_loop(base, make_pose([14.1, 5.0, 0.0], _yaw(40.0)))
    assert is_loop(base, make_pose([10.0, 5.0, 0.0], _yaw(69.0)))
    assert not is_loop(base, make_pose([10.0, 5.0, 0.0], _yaw(71.0)))
    # same place driven the other way: not a loop
    assert not is_loop(base, make_pose([10.0, 5.0, 0.0], _yaw(220.0)))
    # rotation about another axis counts as well
    tilted = base.copy()
    tilted[:3, :3] = base[:3, :3] @ Rotation.from_euler("x", 35, degrees=True).as_matrix()
    assert not is_loop(base, tilted)
    # parameters
    far = make_pose([16.0, 5.0, 0.0], _yaw(40.0))
    assert is_loop(base, far, max_translation_m=6.5)
    assert is_loop(base, make_pose([10.0, 5.0, 0.0], _yaw(80.0)), max_rotation_deg=45.0)


def test_matrix_matches_pairwise_and_is_symmetric() -> None:
    rng = np.random.default_rng(1)
    poses = np.stack(
        [
            make_pose(
                rng.uniform(-6, 6, 3) * [1, 1, 0.1], Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
            )
            for _ in range(60)
        ]
    )
    labels = loop_label_matrix(poses)
    assert labels.shape == (60, 60) and labels.dtype == bool
    assert not labels.diagonal().any()
    assert np.array_equal(labels, labels.T)
    expected = np.array([[i != j and is_loop(poses[i], poses[j]) for j in range(60)] for i in range(60)])
    assert np.array_equal(labels, expected)
    assert 0 < labels.sum() < 60 * 59


def test_relative_distances_known_values() -> None:
    a = np.stack([make_pose([0, 0, 0]), make_pose([3, 4, 0], _yaw(90))])
    b = np.stack([make_pose([0, 0, 0], _yaw(-30))])
    trans, rot = relative_distances(a, b)
    assert np.allclose(trans[:, 0], [0.0, 5.0])
    assert np.allclose(rot[:, 0], [30.0, 120.0])


def test_inter_sequence_labels() -> None:
    seq_a = np.stack([make_pose([x, 0.0, 0.0]) for x in np.arange(0, 20, 1.0)])
    # sequence b drives the same road 1 m to the side, its first half the same way, then reversed
    seq_b = np.stack(
        [make_pose([x, 1.0, 0.0]) for x in np.arange(0, 10, 1.0)]
        + [make_pose([x, 1.0, 0.0], _yaw(180)) for x in np.arange(10, 20, 1.0)]
    )
    labels = inter_sequence_labels(seq_a, seq_b)
    assert labels.shape == (20, 20)
    assert labels[5, 5] and labels[2, 0]
    assert not labels[15, 15]  # opposite direction
    assert not labels[0, 9]  # 9 m apart
    assert labels[:, 10:].sum() == 0


def test_loop_pairs_and_separation() -> None:
    labels = np.zeros((30, 30), dtype=bool)
    labels[3, 1] = labels[1, 3] = True
    labels[25, 2] = True  # only one triangle given
    pairs = loop_pairs(labels)
    assert pairs.tolist() == [[1, 3], [2, 25]]
    assert loop_pairs(labels, min_separation=20).tolist() == [[2, 25]]


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="N x 4 x 4"):
        loop_label_matrix(np.eye(4))
    with pytest.raises(ValueError, match="non-finite"):
        loop_label_matrix(np.full((2, 4, 4), np.nan))
