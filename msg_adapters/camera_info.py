"""Convert ``sensor_msgs/CameraInfo`` to core camera intrinsics and back."""

from __future__ import annotations

from typing import Any

import numpy as np

from loopgnn_ros.core.types import CameraIntrinsics
from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory
from msg_adapters.stamps import make_header

__all__ = ["camera_info_to_intrinsics", "intrinsics_to_camera_info"]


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


def intrinsics_to_camera_info(
    intrinsics: CameraIntrinsics, stamp_ns: int, frame_id: str, factory: MessageFactory | None = None
) -> Any:
    """Return the ``sensor_msgs/CameraInfo`` of a distortion-free pinhole camera.

    ``K`` and ``P`` hold the intrinsics, ``R`` is the identity, ``D`` five zeros (``plumb_bob``).

    Args:
        intrinsics: focal lengths, principal point and image size.
        stamp_ns: header stamp in nanoseconds.
        frame_id: the camera's optical frame.
        factory: message binding (rclpy by default).
    """
    factory = resolve_factory(factory)
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    return factory.make(
        "sensor_msgs/msg/CameraInfo",
        header=make_header(stamp_ns, frame_id, factory),
        height=int(intrinsics.height),
        width=int(intrinsics.width),
        distortion_model="plumb_bob",
        d=factory.float_sequence(np.zeros(5)),
        k=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
        r=np.eye(3).reshape(-1),
        p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0,
        binning_y=0,
        roi=factory.make(
            "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
