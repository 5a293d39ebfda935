import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from loopgnn_ros.core.types import CameraIntrinsics


def _rclpy_info(k, p, width=1024, height=544):
    from sensor_msgs.msg import CameraInfo

    return CameraInfo(width=width, height=height, k=np.asarray(k, float), p=np.asarray(p, float))


K = [477.6, 0.0, 499.5, 0.0, 477.6, 252.0, 0.0, 0.0, 1.0]
P = [470.0, 0.0, 500.0, 0.0, 0.0, 471.0, 250.0, 0.0, 0.0, 0.0, 1.0, 0.0]


def test_rclpy_camera_info_k_and_p():
    info = _rclpy_info(K, P)
    assert ma.camera_info_to_intrinsics(info) == CameraIntrinsics(477.6, 477.6, 499.5, 252.0, 1024, 544)
    assert ma.camera_info_to_intrinsics(info, use_projection=True) == CameraIntrinsics(
        470.0, 471.0, 500.0, 250.0, 1024, 544
    )


@pytest.mark.parametrize("store", [Stores.ROS2_JAZZY, Stores.ROS1_NOETIC])
def test_rosbags_camera_info(store):
    typestore = get_typestore(store)
    cls = typestore.types["sensor_msgs/msg/CameraInfo"]
    names = {f for f in cls.__dataclass_fields__ if f != "__msgtype__"}
    k_name = "k" if "k" in names else "K"
    fields = {name: None for name in names}
    fields.update(width=640, height=480, distortion_model="plumb_bob", binning_x=0, binning_y=0)
    for name in names:
        if name.lower() in ("d", "k", "r", "p"):
            size = {"d": 5, "k": 9, "r": 9, "p": 12}[name.lower()]
            fields[name] = np.zeros(size)
    fields[k_name] = np.asarray(K)
    header_cls = typestore.types["std_msgs/msg/Header"]
    time_cls = typestore.types["builtin_interfaces/msg/Time"]
    header_fields = {"stamp": time_cls(sec=0, nanosec=0), "frame_id": "cam"}
    if "seq" in header_cls.__dataclass_fields__:
        header_fields["seq"] = 0
    fields["header"] = header_cls(**header_fields)
    fields["roi"] = typestore.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    info = cls(**fields)
    intrinsics = ma.camera_info_to_intrinsics(info)
    assert (intrinsics.fx, intrinsics.cx, intrinsics.cy, intrinsics.width) == (477.6, 499.5, 252.0, 640)


def test_uncalibrated_camera_rejected():
    with pytest.raises(ValueError, match="uncalibrated"):
        ma.camera_info_to_intrinsics(_rclpy_info(np.zeros(9), np.zeros(12)))
    with pytest.raises(ValueError, match="size"):
        ma.camera_info_to_intrinsics(_rclpy_info(K, P, width=0))


@pytest.mark.parametrize("binding", ["rclpy", "rosbags"])
def test_intrinsics_round_trip_through_camera_info(binding):
    intrinsics = CameraIntrinsics(477.6, 476.1, 499.5, 252.25, 1024, 544)
    factory = None
    if binding == "rosbags":
        typestore = get_typestore(Stores.ROS2_JAZZY)
        factory = ma.TypestoreFactory(typestore)
    info = ma.intrinsics_to_camera_info(intrinsics, 1_700_000_000_123_456_789, "cam", factory)
    if binding == "rosbags":  # through CDR and back, as a bag stores it
        raw = typestore.serialize_cdr(info, "sensor_msgs/msg/CameraInfo")
        info = typestore.deserialize_cdr(raw, "sensor_msgs/msg/CameraInfo")
    assert ma.camera_info_to_intrinsics(info) == intrinsics
    assert ma.camera_info_to_intrinsics(info, use_projection=True) == intrinsics
    assert ma.header_stamp_ns(info) == 1_700_000_000_123_456_789 and info.header.frame_id == "cam"
    assert info.distortion_model == "plumb_bob" and list(info.d) == [0.0] * 5
    np.testing.assert_array_equal(np.asarray(info.r).reshape(3, 3), np.eye(3))
