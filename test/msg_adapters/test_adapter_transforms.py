import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from loopgnn_ros.core.geometry import make_pose

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
POSE = make_pose([1.5, -2.0, 0.25], [0.2, -0.1, 0.4, 0.8])


@pytest.fixture(params=["rclpy", "rosbags"])
def factory(request):
    return ma.RclpyFactory() if request.param == "rclpy" else ma.TypestoreFactory(TYPESTORE)


def test_transform_known_answer(factory):
    quarter_turn = make_pose([1.0, 2.0, 3.0], [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    msg = ma.matrix_to_transform_stamped(quarter_turn, 1_500_000_000, "map", "odom", factory)
    assert (msg.header.frame_id, msg.child_frame_id) == ("map", "odom")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_000)
    t = msg.transform.translation
    assert (t.x, t.y, t.z) == (1.0, 2.0, 3.0)
    np.testing.assert_allclose([msg.transform.rotation.z, msg.transform.rotation.w], [math.sqrt(0.5)] * 2)


def test_tf_message_round_trip(factory):
    transform = ma.matrix_to_transform_stamped(POSE, 7, "map", "odom", factory)
    msg = ma.tf_message([transform], factory)
    assert len(msg.transforms) == 1
    np.testing.assert_allclose(ma.transform_stamped_to_matrix(msg.transforms[0]), POSE, atol=1e-12)


def test_tf_message_serialises_with_the_standard_definition():
    transform = ma.matrix_to_transform_stamped(POSE, 7, "map", "odom", ma.TypestoreFactory(TYPESTORE))
    msg = ma.tf_message([transform], ma.TypestoreFactory(TYPESTORE))
    raw = TYPESTORE.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")
    # the rclpy TFMessage built by make setup (interfaces/tf2_msgs) reads the same bytes
    from rclpy.serialization import deserialize_message
    from tf2_msgs.msg import TFMessage

    back = deserialize_message(bytes(raw), TFMessage)
    np.testing.assert_allclose(ma.transform_stamped_to_matrix(back.transforms[0]), POSE, atol=1e-12)
    assert back.transforms[0].child_frame_id == "odom"


@pytest.mark.parametrize("bad", [np.full((4, 4), np.nan), np.eye(3), 2.0 * np.eye(4)])
def test_bad_matrices_are_refused(bad):
    with pytest.raises(ma.MessageConversionError):
        ma.matrix_to_transform_stamped(bad, 0, "map", "odom")


def test_zero_quaternion_is_refused():
    msg = ma.matrix_to_transform_stamped(POSE, 0, "map", "odom")
    msg.transform.rotation.w = 0.0
    msg.transform.rotation.x = msg.transform.rotation.y = msg.transform.rotation.z = 0.0
    with pytest.raises(ma.MessageConversionError):
        ma.transform_stamped_to_matrix(msg)
