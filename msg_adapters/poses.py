"""Convert ``geometry_msgs/Pose``, ``PoseStamped`` and ``nav_msgs/Odometry`` to core poses and back."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import is_valid_pose, matrix_to_quaternion, quaternion_to_matrix
from loopgnn_ros.core.types import StampedPose
from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory
from msg_adapters.stamps import header_stamp_ns, make_header

__all__ = [
    "covariance_from_msg",
    "covariance_to_msg",
    "matrix_to_pose_msg",
    "odometry_to_stamped_pose",
    "pose_msg_to_matrix",
    "pose_stamped_to_stamped_pose",
    "rigid_parts",
    "stamped_pose_from_msg",
    "stamped_pose_to_odometry",
    "stamped_pose_to_pose_stamped",
    "stamped_poses_to_pose_stamped",
]

FloatArray = npt.NDArray[np.float64]


def pose_msg_to_matrix(pose: Any) -> FloatArray:
    """Return a ``geometry_msgs/Pose`` as a 4x4 matrix (the quaternion is normalised).

    Raises:
        MessageConversionError: if a coordinate is NaN/inf or the quaternion is zero.
    """
    p, q = pose.position, pose.orientation
    translation = np.array([p.x, p.y, p.z], dtype=np.float64)
    quaternion = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.all(np.isfinite(translation)):
        raise MessageConversionError(f"pose position {translation.tolist()} is not finite")
    if not np.all(np.isfinite(quaternion)) or np.linalg.norm(quaternion) < 1e-9:
        raise MessageConversionError(f"pose orientation {quaternion.tolist()} (x, y, z, w) is not a rotation")
    matrix = np.eye(4, dtype=np.float64)
    matrix[:3, :3] = quaternion_to_matrix(quaternion)
    matrix[:3, 3] = translation
    return matrix


def rigid_parts(
    matrix: npt.ArrayLike,
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Return ``((tx, ty, tz), (qx, qy, qz, qw))`` of a 4x4 rigid transform.

    Raises:
        MessageConversionError: if ``matrix`` is not a finite 4x4 rigid transform.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (4, 4) or not is_valid_pose(matrix):
        raise MessageConversionError(f"not a finite 4x4 rigid transform: {matrix.tolist()}")
    x, y, z, w = (float(v) for v in matrix_to_quaternion(matrix[:3, :3]))
    tx, ty, tz = (float(v) for v in matrix[:3, 3])
    return (tx, ty, tz), (x, y, z, w)


def matrix_to_pose_msg(matrix: npt.ArrayLike, factory: MessageFactory | None = None) -> Any:
    """Return a 4x4 rigid transform as a ``geometry_msgs/Pose``.

    Raises:
        MessageConversionError: if ``matrix`` is not a finite 4x4 rigid transform.
    """
    (tx, ty, tz), (x, y, z, w) = rigid_parts(matrix)
    factory = resolve_factory(factory)
    return factory.make(
        "geometry_msgs/msg/Pose",
        position=factory.make("geometry_msgs/msg/Point", x=tx, y=ty, z=tz),
        orientation=factory.make("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
    )


def covariance_from_msg(covariance: Any) -> FloatArray:
    """Return a row-major ``float64[36]`` covariance field as a 6x6 matrix.

    Raises:
        MessageConversionError: if it does not have 36 finite entries.
    """
    values = np.asarray(covariance, dtype=np.float64).reshape(-1)
    if values.size != 36 or not np.all(np.isfinite(values)):
        raise MessageConversionError(f"covariance must have 36 finite entries, got {values.tolist()}")
    return values.reshape(6, 6).copy()


def covariance_to_msg(covariance: npt.ArrayLike) -> FloatArray:
    """Return a 6x6 covariance as the flat ``float64[36]`` array both bindings accept."""
    values = np.asarray(covariance, dtype=np.float64)
    if values.size != 36 or not np.all(np.isfinite(values)):
        raise MessageConversionError(f"covariance must be 6x6 and finite, got shape {values.shape}")
    return np.ascontiguousarray(values.reshape(36))


def odometry_to_stamped_pose(msg: Any) -> StampedPose:
    """Return the pose, stamp and pose covariance of a ``nav_msgs/Odometry`` (``T_odom_child``)."""
    return StampedPose(
        stamp_ns=header_stamp_ns(msg),
        pose=pose_msg_to_matrix(msg.pose.pose),
        covariance=covariance_from_msg(msg.pose.covariance),
    )


def pose_stamped_to_stamped_pose(msg: Any) -> StampedPose:
    """Return the pose and stamp of a ``geometry_msgs/PoseStamped`` (zero covariance)."""
    return StampedPose(stamp_ns=header_stamp_ns(msg), pose=pose_msg_to_matrix(msg.pose))


def stamped_pose_from_msg(msg: Any) -> StampedPose:
    """Return a StampedPose from an Odometry, PoseWithCovarianceStamped or PoseStamped message."""
    inner = msg.pose
    if hasattr(inner, "covariance"):
        return StampedPose(
            stamp_ns=header_stamp_ns(msg),
            pose=pose_msg_to_matrix(inner.pose),
            covariance=covariance_from_msg(inner.covariance),
        )
    return pose_stamped_to_stamped_pose(msg)


def stamped_pose_to_odometry(
    pose: StampedPose,
    *,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    twist: npt.ArrayLike | None = None,
    factory: MessageFactory | None = None,
) -> Any:
    """Return a ``nav_msgs/Odometry`` for a StampedPose.

    Args:
        pose: the pose ``T_frame_child`` and its covariance.
        frame_id: the odometry frame.
        child_frame_id: the body frame.
        twist: optional ``[6]`` body-frame linear and angular velocity; zeros by default.
        factory: message binding (rclpy by default).
    """
    factory = resolve_factory(factory)
    velocity = np.zeros(6) if twist is None else np.asarray(twist, dtype=np.float64).reshape(6)

    def vector(values: FloatArray) -> Any:
        x, y, z = (float(v) for v in values)
        return factory.make("geometry_msgs/msg/Vector3", x=x, y=y, z=z)

    return factory.make(
        "nav_msgs/msg/Odometry",
        header=make_header(pose.stamp_ns, frame_id, factory),
        child_frame_id=str(child_frame_id),
        pose=factory.make(
            "geometry_msgs/msg/PoseWithCovariance",
            pose=matrix_to_pose_msg(pose.pose, factory),
            covariance=covariance_to_msg(pose.covariance),
        ),
        twist=factory.make(
            "geometry_msgs/msg/TwistWithCovariance",
            twist=factory.make(
                "geometry_msgs/msg/Twist", linear=vector(velocity[:3]), angular=vector(velocity[3:])
            ),
            covariance=np.zeros(36, dtype=np.float64),
        ),
    )


def stamped_pose_to_pose_stamped(
    pose: StampedPose, *, frame_id: str = "odom", factory: MessageFactory | None = None
) -> Any:
    """Return a ``geometry_msgs/PoseStamped`` for a StampedPose (its covariance is dropped)."""
    factory = resolve_factory(factory)
    return factory.make(
        "geometry_msgs/msg/PoseStamped",
        header=make_header(pose.stamp_ns, frame_id, factory),
        pose=matrix_to_pose_msg(pose.pose, factory),
    )


def stamped_poses_to_pose_stamped(
    poses: Sequence[StampedPose], *, frame_id: str = "odom", factory: MessageFactory | None = None
) -> list[Any]:
    """Return ``geometry_msgs/PoseStamped`` messages for many poses at once (a path's, 10x faster).

    The same messages as :func:`stamped_pose_to_pose_stamped` one by one: quaternions with ``w >= 0``.

    Raises:
        MessageConversionError: if a pose is not a finite 4x4 rigid transform.
    """
    if not poses:
        return []
    factory = resolve_factory(factory)
    matrices = np.asarray([p.pose for p in poses], dtype=np.float64)
    for matrix in matrices[~_rigid(matrices)]:
        raise MessageConversionError(f"not a finite 4x4 rigid transform: {matrix.tolist()}")
    quats = Rotation.from_matrix(matrices[:, :3, :3]).as_quat()
    quats[quats[:, 3] < 0.0] *= -1.0
    stamps = np.asarray([int(p.stamp_ns) for p in poses], dtype=np.int64)
    for stamp in stamps[np.abs(stamps // 1_000_000_000 + 0.5) > 2**31]:
        raise MessageConversionError(f"stamp {stamp} ns does not fit builtin_interfaces/Time (int32 sec)")
    make = factory.make
    out = []
    for sec, nsec, (x, y, z), (qx, qy, qz, qw) in zip(
        (stamps // 1_000_000_000).tolist(),
        (stamps % 1_000_000_000).tolist(),
        matrices[:, :3, 3].tolist(),
        quats.tolist(),
        strict=True,
    ):
        stamp = make("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)
        out.append(
            make(
                "geometry_msgs/msg/PoseStamped",
                header=make("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id),
                pose=make(
                    "geometry_msgs/msg/Pose",
                    position=make("geometry_msgs/msg/Point", x=x, y=y, z=z),
                    orientation=make("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return out


def _rigid(matrices: FloatArray, tol: float = 1e-3) -> npt.NDArray[np.bool_]:
    """Return which of ``[N, 4, 4]`` matrices are finite rigid transforms (:func:`is_valid_pose`'s test)."""
    n = len(matrices)
    ok = np.all(np.isfinite(matrices.reshape(n, -1)), axis=1)
    safe = np.where(ok[:, None, None], matrices, np.eye(4))
    rot = safe[:, :3, :3]
    gram = np.einsum("nji,njk->nik", rot, rot)
    ok &= np.all(np.abs(gram - np.eye(3)).reshape(n, -1) <= tol + 1e-5, axis=1)
    ok &= np.abs(np.linalg.det(rot) - 1.0) < tol
    ok &= np.all(np.abs(safe[:, 3] - [0.0, 0.0, 0.0, 1.0]) <= tol + 1e-5, axis=1)
    return np.asarray(ok)
