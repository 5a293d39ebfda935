"""Convert 4x4 transforms to ``geometry_msgs/TransformStamped`` and ``tf2_msgs/TFMessage`` and back."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import quaternion_to_matrix
from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory
from msg_adapters.poses import rigid_parts
from msg_adapters.stamps import make_header

__all__ = ["matrix_to_transform_stamped", "tf_message", "transform_stamped_to_matrix"]

FloatArray = npt.NDArray[np.float64]


def matrix_to_transform_stamped(
    matrix: npt.ArrayLike,
    stamp_ns: int,
    parent_frame: str,
    child_frame: str,
    factory: MessageFactory | None = None,
) -> Any:
    """Return ``T_parent_child`` (4x4) as a ``geometry_msgs/TransformStamped`` (header = parent frame).

    Raises:
        MessageConversionError: if ``matrix`` is not a finite 4x4 rigid transform.
    """
    (tx, ty, tz), (x, y, z, w) = rigid_parts(matrix)
    factory = resolve_factory(factory)
    return factory.make(
        "geometry_msgs/msg/TransformStamped",
        header=make_header(stamp_ns, parent_frame, factory),
        child_frame_id=str(child_frame),
        transform=factory.make(
            "geometry_msgs/msg/Transform",
            translation=factory.make("geometry_msgs/msg/Vector3", x=tx, y=ty, z=tz),
            rotation=factory.make("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
        ),
    )


def transform_stamped_to_matrix(msg: Any) -> FloatArray:
    """Return the transform of a ``geometry_msgs/TransformStamped`` as a 4x4 matrix ``T_parent_child``.

    Raises:
        MessageConversionError: if a coordinate is not finite or the quaternion is zero.
    """
    t, q = msg.transform.translation, msg.transform.rotation
    translation = np.array([t.x, t.y, t.z], dtype=np.float64)
    quaternion = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.all(np.isfinite(translation)):
        raise MessageConversionError(f"transform translation {translation.tolist()} is not finite")
    if not np.all(np.isfinite(quaternion)) or np.linalg.norm(quaternion) < 1e-9:
        raise MessageConversionError(
            f"transform rotation {quaternion.tolist()} (x, y, z, w) is not a rotation"
        )
    matrix = np.eye(4, dtype=np.float64)
    matrix[:3, :3] = quaternion_to_matrix(quaternion)
    matrix[:3, 3] = translation
    return matrix


def tf_message(transforms: Sequence[Any], factory: MessageFactory | None = None) -> Any:
    """Return a ``tf2_msgs/TFMessage`` holding ``transforms`` (TransformStamped messages)."""
    return resolve_factory(factory).make("tf2_msgs/msg/TFMessage", transforms=list(transforms))
