"""Conversions between ROS messages (rclpy classes or rosbags dataclasses) and core types.

Readers (``*_to_array``, ``*_from_msg``, ``*_to_stamped_pose``) only read attributes, so they accept
rclpy messages and rosbags-deserialised dataclasses alike. Writers build rclpy messages by default, or
rosbags dataclasses when given ``factory=TypestoreFactory(typestore)``. Every malformed input raises
:class:`MessageConversionError` (a ValueError) saying what is wrong.
"""

from msg_adapters.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info
from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, RclpyFactory, TypestoreFactory, resolve_factory
from msg_adapters.images import (
    SUPPORTED_ENCODINGS,
    array_to_compressed_msg,
    array_to_image_msg,
    compressed_msg_to_array,
    decode_image_msg,
    image_msg_to_array,
)
from msg_adapters.loop_closures import (
    KEYFRAME_TYPE,
    LOOP_CLOSURE_ARRAY_TYPE,
    LOOP_CLOSURE_TYPE,
    body_t_camera_from_msg,
    keyframe_from_msg,
    keyframe_to_msg,
    loop_closure_from_msg,
    loop_closure_to_msg,
    loop_closures_from_array_msg,
    loop_closures_to_array_msg,
)
from msg_adapters.poses import (
    covariance_from_msg,
    covariance_to_msg,
    matrix_to_pose_msg,
    odometry_to_stamped_pose,
    pose_msg_to_matrix,
    pose_stamped_to_stamped_pose,
    stamped_pose_from_msg,
    stamped_pose_to_odometry,
    stamped_pose_to_pose_stamped,
    stamped_poses_to_pose_stamped,
)
from msg_adapters.stamps import header_stamp_ns, make_header, ns_to_stamp, restamp_cdr_header, stamp_to_ns
from msg_adapters.transforms import matrix_to_transform_stamped, tf_message, transform_stamped_to_matrix
from msg_adapters.typestore import (
    LOOPGNN_MESSAGE_NAMES,
    find_msg_dir,
    loopgnn_msg_definitions,
    register_loopgnn_types,
)

__all__ = [
    "KEYFRAME_TYPE",
    "LOOPGNN_MESSAGE_NAMES",
    "LOOP_CLOSURE_ARRAY_TYPE",
    "LOOP_CLOSURE_TYPE",
    "SUPPORTED_ENCODINGS",
    "MessageConversionError",
    "MessageFactory",
    "RclpyFactory",
    "TypestoreFactory",
    "array_to_compressed_msg",
    "array_to_image_msg",
    "body_t_camera_from_msg",
    "camera_info_to_intrinsics",
    "compressed_msg_to_array",
    "covariance_from_msg",
    "covariance_to_msg",
    "decode_image_msg",
    "find_msg_dir",
    "header_stamp_ns",
    "image_msg_to_array",
    "intrinsics_to_camera_info",
    "keyframe_from_msg",
    "keyframe_to_msg",
    "loop_closure_from_msg",
    "loop_closure_to_msg",
    "loop_closures_from_array_msg",
    "loop_closures_to_array_msg",
    "loopgnn_msg_definitions",
    "make_header",
    "matrix_to_pose_msg",
    "matrix_to_transform_stamped",
    "ns_to_stamp",
    "odometry_to_stamped_pose",
    "pose_msg_to_matrix",
    "pose_stamped_to_stamped_pose",
    "register_loopgnn_types",
    "resolve_factory",
    "restamp_cdr_header",
    "stamp_to_ns",
    "stamped_pose_from_msg",
    "stamped_pose_to_odometry",
    "stamped_pose_to_pose_stamped",
    "stamped_poses_to_pose_stamped",
    "tf_message",
    "transform_stamped_to_matrix",
]
