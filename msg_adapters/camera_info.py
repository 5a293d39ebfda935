"""Convert ``sensor_msgs/CameraInfo`` to core camera intrinsics."""

from __future__ import annotations

from typing import Any

import numpy as np

from loopgnn_ros.core.types import CameraIntrinsics
from msg_adapters.errors import MessageConversionError

__all__ = ["camera_info_to_intrinsics"]


def _field(msg: Any, name: str) -> np.ndarray:
    """Return a matrix field by its ROS 2 (``k``) or ROS 1 (``K``) name as a flat float64 array."""
    value = getattr(msg, name, None)
    if value is None:
        value = getattr(msg, name.upper())
    return np.asarray(value, dtype=np.float64).reshape(-1)


def camera_info_to_intrinsics(msg: Any, *, use_projection: bool = False) -> CameraIntrinsics:
    """Return the pinhole intrinsics of a ``sensor_msgs/CameraInfo``.

    Args:
        msg: the CameraInfo (rclpy, or rosbags from a ROS 1 or ROS 2 typestore).
        use_projection: take fx, fy, cx, cy from the projection matrix ``P`` (rectified images)
            instead of the camera matrix ``K`` (raw images).

    Raises:
        MessageConversionError: if the camera is uncalibrated (zero focal length) or has no size.
    """
    if use_projection:
        p = _field(msg, "p")
        if p.size != 12:
            raise MessageConversionError(f"CameraInfo P must have 12 entries, got {p.size}")
        fx, fy, cx, cy = p[0], p[5], p[2], p[6]
    else:
        k = _field(msg, "k")
        if k.size != 9:
            raise MessageConversionError(f"CameraInfo K must have 9 entries, got {k.size}")
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    width, height = int(msg.width), int(msg.height)
    values = np.array([fx, fy, cx, cy])
    if not np.all(np.isfinite(values)) or fx <= 0.0 or fy <= 0.0:
        raise MessageConversionError(
            f"CameraInfo is uncalibrated or invalid (fx={fx}, fy={fy}, cx={cx}, cy={cy}): "
            "calibrate the camera or give the dataset's intrinsics"
        )
    if width <= 0 or height <= 0:
        raise MessageConversionError(f"CameraInfo has no image size ({width}x{height})")
    return CameraIntrinsics(
        fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), width=width, height=height
    )
