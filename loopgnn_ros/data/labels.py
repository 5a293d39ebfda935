"""Ground-truth loop labels from body poses: relative translation and rotation below thresholds.

A pair (i, j) is a loop when the relative pose of the two body frames, ``inv(T_w_i) @ T_w_j``, has a
translation shorter than ``max_translation_m`` and a rotation angle smaller than ``max_rotation_deg``
(the paper's 4 m and 30°). The matrices are symmetric; the diagonal is False.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import relative_pose, rotation_angle_deg

__all__ = [
    "inter_sequence_labels",
    "is_loop",
    "loop_label_matrix",
    "loop_pairs",
    "relative_distances",
]

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

_CHUNK = 1024


def _as_poses(poses: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{what} must be an [N x 4 x 4] array of poses, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite entries: clean the ground truth first")
    return arr


def relative_distances(poses_a: npt.ArrayLike, poses_b: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return ``[Na x Nb]`` relative translation norms (m) and rotation angles (deg) between body poses."""
    a = _as_poses(poses_a, "poses_a")
    b = _as_poses(poses_b, "poses_b")
    trans = np.empty((len(a), len(b)), dtype=np.float64)
    rot = np.empty((len(a), len(b)), dtype=np.float64)
    pos_b = b[:, :3, 3]
    for start in range(0, len(a), _CHUNK):
        block = a[start : start + _CHUNK]
        # |inv(T_a) T_b|.t = |R_a^T (t_b - t_a)| = |t_b - t_a|
        diff = pos_b[None, :, :] - block[:, None, :3, 3]
        trans[start : start + len(block)] = np.linalg.norm(diff, axis=-1)
        # trace(R_a^T R_b) = sum of the element-wise product
        trace = np.einsum("iab,jab->ij", block[:, :3, :3], b[:, :3, :3])
        rot[start : start + len(block)] = np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))
    return trans, rot


def inter_sequence_labels(
    gt_a: npt.ArrayLike,
    gt_b: npt.ArrayLike,
    *,
    max_translation_m: float = 4.0,
    max_rotation_deg: float = 30.0,
) -> BoolArray:
    """Return ``[Na x Nb]`` loop labels between two sequences whose ground truth shares a world frame."""
    trans, rot = relative_distances(gt_a, gt_b)
    return (trans < max_translation_m) & (rot < max_rotation_deg)


def loop_label_matrix(
    gt_poses: npt.ArrayLike, *, max_translation_m: float = 4.0, max_rotation_deg: float = 30.0
) -> BoolArray:
    """Return the ``[N x N]`` symmetric loop labels of one sequence's body poses (diagonal False)."""
    labels = inter_sequence_labels(
        gt_poses, gt_poses, max_translation_m=max_translation_m, max_rotation_deg=max_rotation_deg
    )
    np.fill_diagonal(labels, False)
    return labels


def is_loop(
    pose_a: npt.ArrayLike,
    pose_b: npt.ArrayLike,
    *,
    max_translation_m: float = 4.0,
    max_rotation_deg: float = 30.0,
) -> bool:
    """Return True if two body poses are a ground-truth loop."""
    rel = relative_pose(pose_a, pose_b)
    return bool(
        float(np.linalg.norm(rel[:3, 3])) < max_translation_m
        and rotation_angle_deg(rel[:3, :3]) < max_rotation_deg
    )


def loop_pairs(labels: npt.ArrayLike, *, min_separation: int = 1) -> npt.NDArray[np.int64]:
    """Return the ``[P x 2]`` pairs ``(i, j)``, ``i < j``, labelled loops with ``j - i >= min_separation``.

    ``min_separation=20`` leaves out the pairs inside a retrieval's recent-keyframe window.
    """
    mat = np.asarray(labels, dtype=bool)
    if mat.ndim != 2 or mat.shape[0] != mat.shape[1]:
        raise ValueError(f"labels must be a square matrix, got shape {mat.shape}")
    i, j = np.nonzero(np.triu(mat | mat.T, k=max(1, int(min_separation))))
    return np.stack([i, j], axis=1).astype(np.int64)
