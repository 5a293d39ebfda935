import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from loopgnn_ros.core.geometry import make_pose, quaternion_to_matrix
from loopgnn_ros.core.types import StampedPose

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
POSE = make_pose([1.5, -2.0, 0.25], [0.2, -0.1, 0.4, 0.8])
COV = np.diag(np.arange(1.0, 7.0)) + 0.01


@pytest.fixture(params=["rclpy", "rosbags"])
def factory(request):
    return ma.RclpyFactory() if request.param == "rclpy" else ma.TypestoreFactory(TYPESTORE)


def test_pose_known_answer(factory):
    quarter_turn = make_pose([1.0, 2.0, 3.0], [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    msg = ma.matrix_to_pose_msg(quarter_turn, factory)
    assert (msg.position.x, msg.position.y, msg.position.z) == (1.0, 2.0, 3.0)
    np.testing.assert_allclose([msg.orientation.z, msg.orientation.w], [math.sqrt(0.5)] * 2)
    matrix = ma.pose_msg_to_matrix(msg)
    np.testing.assert_allclose(matrix[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_odometry_round_trip(factory):
    sent = StampedPose(stamp_ns=1_234_567_890_123, pose=POSE, covariance=COV)
    msg = ma.stamped_pose_to_odometry(
        sent, frame_id="odom", child_frame_id="base", twist=np.arange(6.0), factory=factory
    )
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base")
    assert msg.twist.twist.angular.z == 5.0
    got = ma.odometry_to_stamped_pose(msg)
    assert got.stamp_ns == sent.stamp_ns
    np.testing.assert_allclose(got.pose, POSE, atol=1e-12)
    np.testing.assert_array_equal(got.covariance, COV)
    np.testing.assert_allclose(ma.stamped_pose_from_msg(msg).pose, POSE, atol=1e-12)


def test_pose_stamped_round_trip(factory):
    sent = StampedPose(stamp_ns=99, pose=POSE)
    msg = ma.stamped_pose_to_pose_stamped(sent, frame_id="map", factory=factory)
    got = ma.pose_stamped_to_stamped_pose(msg)
    assert got.stamp_ns == 99
    np.testing.assert_allclose(got.pose, POSE, atol=1e-12)
    np.testing.assert_array_equal(ma.stamped_pose_from_msg(msg).covariance, np.zeros((6, 6)))


def test_many_poses_at_once_equal_one_by_one(factory):
    """The path conversion gives the messages of the one-by-one one, and refuses what it refuses."""
    rng = np.random.default_rng(0)
    poses = []
    for _k in range(50):
        q = rng.normal(size=4)
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(q / np.linalg.norm(q))
        pose[:3, 3] = rng.normal(size=3)
        poses.append(StampedPose(stamp_ns=int(rng.integers(-(10**12), 10**18)), pose=pose))
    many = ma.stamped_poses_to_pose_stamped(poses, frame_id="map", factory=factory)
    for sent, msg in zip(poses, many, strict=True):
        one = ma.stamped_pose_to_pose_stamped(sent, frame_id="map", factory=factory)
        assert msg.header.frame_id == "map" and msg.header.stamp == one.header.stamp
        got = [getattr(msg.pose.orientation, a) for a in "xyzw"]
        np.testing.assert_allclose(got, [getattr(one.pose.orientation, a) for a in "xyzw"], atol=1e-12)
        np.testing.assert_allclose(ma.pose_stamped_to_stamped_pose(msg).pose, sent.pose, atol=1e-12)
    assert ma.stamped_poses_to_pose_stamped([], factory=factory) == []
    bad = [*poses[:3], StampedPose(stamp_ns=1, pose=np.full((4, 4), np.nan))]
    with pytest.raises(ma.MessageConversionError):
        ma.stamped_poses_to_pose_stamped(bad, factory=factory)
    with pytest.raises(ma.MessageConversionError):
        ma.stamped_poses_to_pose_stamped([StampedPose(stamp_ns=2**62, pose=np.eye(4))], factory=factory)


def test_serialised_odometry_round_trip():
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message

    sent = StampedPose(stamp_ns=5, pose=POSE, covariance=COV)
    rclpy_back = deserialize_message(serialize_message(ma.stamped_pose_to_odometry(sent)), Odometry)
    np.testing.assert_allclose(ma.odometry_to_stamped_pose(rclpy_back).pose, POSE, atol=1e-12)
    msg = ma.stamped_pose_to_odometry(sent, factory=ma.TypestoreFactory(TYPESTORE))
    raw = TYPESTORE.serialize_cdr(msg, "nav_msgs/msg/Odometry")
    bag_back = TYPESTORE.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
    np.testing.assert_array_equal(ma.odometry_to_stamped_pose(bag_back).covariance, COV)


def test_unnormalised_quaternion_is_normalised(factory):
    msg = ma.matrix_to_pose_msg(np.eye(4), factory)
    msg.orientation.w = 2.0
    np.testing.assert_allclose(ma.pose_msg_to_matrix(msg), np.eye(4))


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("position.x", math.nan, "position"),
        ("position.z", math.inf, "position"),
        ("orientation.w", math.nan, "orientation"),
    ],
)
def test_non_finite_pose_rejected(factory, field, value, match):
    msg = ma.matrix_to_pose_msg(POSE, factory)
    part, name = field.split(".")
    setattr(getattr(msg, part), name, value)
    with pytest.raises(ValueError, match=match):
        ma.pose_msg_to_matrix(msg)


def test_zero_quaternion_rejected(factory):
    msg = ma.matrix_to_pose_msg(POSE, factory)
    for name in "xyzw":
        setattr(msg.orientation, name, 0.0)
    with pytest.raises(ValueError, match="orientation"):
        ma.pose_msg_to_matrix(msg)


def test_non_finite_covariance_rejected(factory):
    msg = ma.stamped_pose_to_odometry(StampedPose(stamp_ns=0, pose=POSE), factory=factory)
    cov = np.zeros(36)
    cov[7] = math.nan
    msg.pose.covariance = cov
    with pytest.raises(ValueError, match="covariance"):
        ma.odometry_to_stamped_pose(msg)


def test_non_rigid_matrix_rejected():
    with pytest.raises(ValueError, match="rigid"):
        ma.matrix_to_pose_msg(np.diag([2.0, 1.0, 1.0, 1.0]))
