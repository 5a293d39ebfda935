"""SE(3) helpers: construction, inversion, relative poses and pose errors.

Poses are 4x4 float64 matrices. Quaternions are ``(x, y, z, w)`` as in ROS messages.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "BODY_T_OPTICAL",
    "camera_relative_pose",
    "invert",
    "is_valid_pose",
    "make_pose",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "relative_pose",
    "rotation_angle_deg",
    "rotation_error_deg",
    "translation_direction_error",
]

FloatArray = npt.NDArray[np.float64]

#: Rotation taking a camera optical frame (z forward, x right, y down) into a ROS body frame
#: (x forward, y left, z up) for a camera looking straight ahead: ``T_body_camera`` default.
BODY_T_OPTICAL: FloatArray = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ],
    dtype=np.float64,
)


def quaternion_to_matrix(q_xyzw: npt.ArrayLike) -> FloatArray:
    """Return the 3x3 rotation of a quaternion ``(x, y, z, w)``; it is normalised first.

    Raises:
        ValueError: if the quaternion has a non-finite entry or zero norm.
    """
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-12:
        raise ValueError(f"invalid quaternion {q.tolist()}: must be finite and non-zero")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def matrix_to_quaternion(rotation: npt.ArrayLike) -> FloatArray:
    """Return the quaternion ``(x, y, z, w)`` with ``w >= 0`` of a 3x3 rotation matrix."""
    m = np.asarray(rotation, dtype=np.float64)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return quat if quat[3] >= 0.0 else -quat


def make_pose(translation: npt.ArrayLike, rotation: npt.ArrayLike | None = None) -> FloatArray:
    """Build a 4x4 pose from a translation and a 3x3 rotation or ``(x, y, z, w)`` quaternion."""
    pose = np.eye(4, dtype=np.float64)
    pose[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    if rotation is not None:
        rot = np.asarray(rotation, dtype=np.float64)
        pose[:3, :3] = quaternion_to_matrix(rot) if rot.shape == (4,) else rot.reshape(3, 3)
    return pose


def invert(pose: npt.ArrayLike) -> FloatArray:
    """Return the inverse of a rigid 4x4 transform."""
    p = np.asarray(pose, dtype=np.float64)
    inv = np.eye(4, dtype=np.float64)
    rot_t = p[:3, :3].T
    inv[:3, :3] = rot_t
    inv[:3, 3] = -rot_t @ p[:3, 3]
    return inv


def relative_pose(pose_a: npt.ArrayLike, pose_b: npt.ArrayLike) -> FloatArray:
    """Return ``T_a_b = inv(T_w_a) @ T_w_b``: frame b expressed in frame a."""
    return invert(pose_a) @ np.asarray(pose_b, dtype=np.float64)


def camera_relative_pose(
    body_pose_query: npt.ArrayLike,
    body_pose_match: npt.ArrayLike,
    body_t_camera: npt.ArrayLike = BODY_T_OPTICAL,
) -> FloatArray:
    """Return ``T_query_match`` between two camera frames given body poses and the extrinsic."""
    ext = np.asarray(body_t_camera, dtype=np.float64)
    cam_q = np.asarray(body_pose_query, dtype=np.float64) @ ext
    cam_m = np.asarray(body_pose_match, dtype=np.float64) @ ext
    return relative_pose(cam_q, cam_m)


def rotation_angle_deg(rotation: npt.ArrayLike) -> float:
    """Return the angle in degrees of a rotation matrix (geodesic distance to identity)."""
    r = np.asarray(rotation, dtype=np.float64)[:3, :3]
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def rotation_error_deg(rot_gt: npt.ArrayLike, rot_est: npt.ArrayLike) -> float:
    """Return the geodesic rotation error ``acos((tr(R_gt^T R_est) - 1) / 2)`` in degrees (RPE)."""
    a = np.asarray(rot_gt, dtype=np.float64)[:3, :3]
    b = np.asarray(rot_est, dtype=np.float64)[:3, :3]
    return rotation_angle_deg(a.T @ b)


def translation_direction_error(t_gt: npt.ArrayLike, t_est: npt.ArrayLike) -> float:
    """Return the L2 distance of the unit-normalised translation vectors (scale-free ATE).

    Returns NaN when either vector is (numerically) zero, where a direction is undefined.
    """
    a = np.asarray(t_gt, dtype=np.float64).reshape(3)
    b = np.asarray(t_est, dtype=np.float64).reshape(3)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return float("nan")
    return float(np.linalg.norm(a / na - b / nb))


def is_valid_pose(pose: npt.ArrayLike, tol: float = 1e-3) -> bool:
    """Return True if ``pose`` is a finite 4x4 rigid transform (orthonormal rotation, det +1)."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.all(np.isfinite(p)):
        return False
    rot = p[:3, :3]
    return bool(
        np.allclose(rot.T @ rot, np.eye(3), atol=tol)
        and abs(np.linalg.det(rot) - 1.0) < tol
        and np.allclose(p[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )
