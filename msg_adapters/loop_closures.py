"""Convert core keyframes and loop closures to ``loopgnn_interfaces`` messages and back."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import BODY_T_OPTICAL
from loopgnn_ros.core.types import Keyframe, LoopClosure
from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory
from msg_adapters.poses import covariance_from_msg, covariance_to_msg, matrix_to_pose_msg, pose_msg_to_matrix
from msg_adapters.stamps import header_stamp_ns, make_header, ns_to_stamp, stamp_to_ns

__all__ = [
    "KEYFRAME_TYPE",
    "LOOP_CLOSURE_ARRAY_TYPE",
    "LOOP_CLOSURE_TYPE",
    "body_t_camera_from_msg",
    "keyframe_from_msg",
    "keyframe_to_msg",
    "loop_closure_from_msg",
    "loop_closure_to_msg",
    "loop_closures_from_array_msg",
    "loop_closures_to_array_msg",
]

KEYFRAME_TYPE = "loopgnn_interfaces/msg/Keyframe"
LOOP_CLOSURE_TYPE = "loopgnn_interfaces/msg/LoopClosure"
LOOP_CLOSURE_ARRAY_TYPE = "loopgnn_interfaces/msg/LoopClosureArray"

_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1


def _uint(value: int, name: str, maximum: int = _UINT64_MAX) -> int:
    number = int(value)
    if not 0 <= number <= maximum:
        raise MessageConversionError(f"{name}={number} does not fit the message's unsigned field")
    return number


def keyframe_to_msg(
    keyframe: Keyframe,
    frame_id: str = "odom",
    child_frame_id: str = "",
    *,
    factory: MessageFactory | None = None,
) -> Any:
    """Return a ``loopgnn_interfaces/Keyframe`` for a core Keyframe (pose ``T_odom_body`` in ``frame_id``)."""
    factory = resolve_factory(factory)
    return factory.make(
        KEYFRAME_TYPE,
        header=make_header(keyframe.stamp_ns, frame_id, factory),
        id=_uint(keyframe.id, "keyframe id"),
        child_frame_id=str(child_frame_id),
        pose=matrix_to_pose_msg(keyframe.pose, factory),
        covariance=covariance_to_msg(keyframe.covariance),
        session=_uint(keyframe.session, "keyframe session", 2**32 - 1),
    )


def keyframe_from_msg(msg: Any) -> Keyframe:
    """Return the core Keyframe of a ``loopgnn_interfaces/Keyframe`` message."""
    return Keyframe(
        id=int(msg.id),
        stamp_ns=header_stamp_ns(msg),
        pose=pose_msg_to_matrix(msg.pose),
        covariance=covariance_from_msg(msg.covariance),
        session=int(msg.session),
    )


def loop_closure_to_msg(
    closure: LoopClosure,
    frame_id: str = "odom",
    body_t_camera: npt.ArrayLike = BODY_T_OPTICAL,
    *,
    camera_frame_id: str = "",
    stamp_ns: int | None = None,
    factory: MessageFactory | None = None,
) -> Any:
    """Return a ``loopgnn_interfaces/LoopClosure`` for a core LoopClosure.

    Args:
        closure: the verified closure (``T_query_match`` between camera frames).
        frame_id: the odometry frame of the keyframe poses (header frame id).
        body_t_camera: the camera extrinsic ``T_body_camera`` the pose graph needs to turn the camera
            relative pose into a body relative pose.
        camera_frame_id: the camera optical frame id.
        stamp_ns: header stamp; the query keyframe's stamp by default.
        factory: message binding (rclpy by default).
    """
    factory = resolve_factory(factory)
    header_ns = closure.query_stamp_ns if stamp_ns is None else stamp_ns
    return factory.make(
        LOOP_CLOSURE_TYPE,
        header=make_header(header_ns, frame_id, factory),
        query_id=_uint(closure.query_id, "query_id"),
        match_id=_uint(closure.match_id, "match_id"),
        query_stamp=ns_to_stamp(closure.query_stamp_ns, factory),
        match_stamp=ns_to_stamp(closure.match_stamp_ns, factory),
        relative_pose=matrix_to_pose_msg(closure.T_query_match, factory),
        body_t_camera=matrix_to_pose_msg(np.asarray(body_t_camera, dtype=np.float64), factory),
        camera_frame_id=str(camera_frame_id),
        metric_scale=bool(closure.metric_scale),
        covariance=covariance_to_msg(closure.covariance),
        score=float(closure.score),
        inlier_ratio=float(closure.inlier_ratio),
        inliers=_uint(closure.inliers, "inliers", _UINT32_MAX),
    )


def loop_closure_from_msg(msg: Any) -> LoopClosure:
    """Return the core LoopClosure of a ``loopgnn_interfaces/LoopClosure`` (see body_t_camera_from_msg)."""
    return LoopClosure(
        query_id=int(msg.query_id),
        match_id=int(msg.match_id),
        query_stamp_ns=stamp_to_ns(msg.query_stamp),
        match_stamp_ns=stamp_to_ns(msg.match_stamp),
        T_query_match=pose_msg_to_matrix(msg.relative_pose),
        metric_scale=bool(msg.metric_scale),
        covariance=covariance_from_msg(msg.covariance),
        score=float(msg.score),
        inlier_ratio=float(msg.inlier_ratio),
        inliers=int(msg.inliers),
    )


def body_t_camera_from_msg(msg: Any) -> npt.NDArray[np.float64]:
    """Return the camera extrinsic ``T_body_camera`` (4x4) carried by a LoopClosure message."""
    return pose_msg_to_matrix(msg.body_t_camera)


def loop_closures_to_array_msg(
    closures: Iterable[LoopClosure],
    *,
    stamp_ns: int,
    frame_id: str = "odom",
    body_t_camera: npt.ArrayLike = BODY_T_OPTICAL,
    camera_frame_id: str = "",
    factory: MessageFactory | None = None,
) -> Any:
    """Return a ``loopgnn_interfaces/LoopClosureArray`` of ``closures`` (possibly none) at ``stamp_ns``."""
    factory = resolve_factory(factory)
    items = [
        loop_closure_to_msg(
            closure,
            frame_id=frame_id,
            body_t_camera=body_t_camera,
            camera_frame_id=camera_frame_id,
            factory=factory,
        )
        for closure in closures
    ]
    return factory.make(
        LOOP_CLOSURE_ARRAY_TYPE, header=make_header(stamp_ns, frame_id, factory), closures=items
    )


def loop_closures_from_array_msg(msg: Any) -> list[LoopClosure]:
    """Return the core LoopClosures of a ``loopgnn_interfaces/LoopClosureArray``."""
    return [loop_closure_from_msg(item) for item in msg.closures]
