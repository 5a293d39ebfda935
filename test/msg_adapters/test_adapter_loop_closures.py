import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma
from loopgnn_ros.core.geometry import BODY_T_OPTICAL, make_pose
from loopgnn_ros.core.types import Keyframe, LoopClosure

TYPESTORE = ma.register_loopgnn_types(get_typestore(Stores.ROS2_JAZZY))
EXTRINSIC = make_pose([0.2, 0.0, 1.1], [-0.5, 0.5, -0.5, 0.5])


@pytest.fixture(params=["rclpy", "rosbags"])
def factory(request):
    return ma.RclpyFactory() if request.param == "rclpy" else ma.TypestoreFactory(TYPESTORE)


def _closure(query_id=41, match_id=3, metric_scale=False):
    return LoopClosure(
        query_id=query_id,
        match_id=match_id,
        query_stamp_ns=1_600_000_000_000_000_123,
        match_stamp_ns=1_599_999_990_500_000_000,
        T_query_match=make_pose([0.0, 0.6, 0.8], [0.05, 0.1, -0.2, 0.97]),
        metric_scale=metric_scale,
        covariance=np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]),
        score=0.8125,
        inlier_ratio=0.5625,
        inliers=118,
    )


def _assert_same_closure(got, sent):
    assert (got.query_id, got.match_id) == (sent.query_id, sent.match_id)
    assert (got.query_stamp_ns, got.match_stamp_ns) == (sent.query_stamp_ns, sent.match_stamp_ns)
    np.testing.assert_allclose(got.T_query_match, sent.T_query_match, atol=1e-12)
    np.testing.assert_array_equal(got.covariance, sent.covariance)
    assert got.metric_scale == sent.metric_scale
    assert (got.score, got.inlier_ratio, got.inliers) == (sent.score, sent.inlier_ratio, sent.inliers)


def test_loop_closure_round_trip(factory):
    sent = _closure()
    msg = ma.loop_closure_to_msg(sent, "odom", EXTRINSIC, camera_frame_id="cam", factory=factory)
    assert msg.header.frame_id == "odom"
    assert ma.header_stamp_ns(msg) == sent.query_stamp_ns
    assert msg.camera_frame_id == "cam"
    _assert_same_closure(ma.loop_closure_from_msg(msg), sent)
    np.testing.assert_allclose(ma.body_t_camera_from_msg(msg), EXTRINSIC, atol=1e-12)


def test_default_extrinsic_is_body_t_optical(factory):
    msg = ma.loop_closure_to_msg(_closure(), factory=factory)
    np.testing.assert_allclose(ma.body_t_camera_from_msg(msg), BODY_T_OPTICAL, atol=1e-12)


def test_loop_closure_array_round_trip(factory):
    sent = [_closure(41, 3), _closure(41, 17, metric_scale=True)]
    msg = ma.loop_closures_to_array_msg(
        sent, stamp_ns=sent[0].query_stamp_ns, frame_id="odom", factory=factory
    )
    assert len(msg.closures) == 2
    got = ma.loop_closures_from_array_msg(msg)
    for g, s in zip(got, sent, strict=True):
        _assert_same_closure(g, s)
    empty = ma.loop_closures_to_array_msg([], stamp_ns=5, factory=factory)
    assert ma.loop_closures_from_array_msg(empty) == []


def test_keyframe_round_trip(factory):
    sent = Keyframe(
        id=2**33,
        stamp_ns=77_000_000_001,
        pose=make_pose([3.0, 4.0, 0.5], [0, 0, 0.6, 0.8]),
        covariance=np.eye(6),
    )
    msg = ma.keyframe_to_msg(sent, "odom", "base_link", factory=factory)
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    got = ma.keyframe_from_msg(msg)
    assert (got.id, got.stamp_ns) == (sent.id, sent.stamp_ns)
    np.testing.assert_allclose(got.pose, sent.pose, atol=1e-12)
    np.testing.assert_array_equal(got.covariance, sent.covariance)


def test_rclpy_serialised_round_trip():
    from loopgnn_interfaces.msg import LoopClosureArray
    from rclpy.serialization import deserialize_message, serialize_message

    sent = [_closure()]
    msg = ma.loop_closures_to_array_msg(sent, stamp_ns=1, body_t_camera=EXTRINSIC)
    back = deserialize_message(serialize_message(msg), LoopClosureArray)
    _assert_same_closure(ma.loop_closures_from_array_msg(back)[0], sent[0])
    np.testing.assert_allclose(ma.body_t_camera_from_msg(back.closures[0]), EXTRINSIC, atol=1e-12)


def test_rclpy_and_rosbags_share_the_wire_format():
    from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
    from rclpy.serialization import deserialize_message, serialize_message

    sent = _closure()
    rclpy_bytes = serialize_message(ma.loop_closure_to_msg(sent, "odom", EXTRINSIC))
    bag_msg = ma.loop_closure_to_msg(sent, "odom", EXTRINSIC, factory=ma.TypestoreFactory(TYPESTORE))
    bag_bytes = bytes(TYPESTORE.serialize_cdr(bag_msg, ma.LOOP_CLOSURE_TYPE))
    assert len(rclpy_bytes) == len(bag_bytes)  # same layout; padding bytes may differ
    _assert_same_closure(
        ma.loop_closure_from_msg(TYPESTORE.deserialize_cdr(rclpy_bytes, ma.LOOP_CLOSURE_TYPE)), sent
    )
    _assert_same_closure(ma.loop_closure_from_msg(deserialize_message(bag_bytes, LoopClosureMsg)), sent)


def test_bag_write_and_read(tmp_path):
    from rosbags.rosbag2 import Reader, Writer

    factory = ma.TypestoreFactory(TYPESTORE)
    sent = [_closure(10 + i, i) for i in range(3)]
    bag = tmp_path / "closures"
    with Writer(bag, version=9) as writer:
        conn = writer.add_connection(
            "/detector/loop_closures", ma.LOOP_CLOSURE_ARRAY_TYPE, typestore=TYPESTORE
        )
        for i, closure in enumerate(sent):
            msg = ma.loop_closures_to_array_msg([closure], stamp_ns=closure.query_stamp_ns, factory=factory)
            writer.write(conn, 1000 + i, TYPESTORE.serialize_cdr(msg, ma.LOOP_CLOSURE_ARRAY_TYPE))
    # a fresh typestore learns the types from the bag's own message definitions
    reader_store = get_typestore(Stores.ROS2_JAZZY)
    got = []
    with Reader(bag) as reader:
        from rosbags.typesys import get_types_from_msg

        for conn in reader.connections:
            reader_store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        for conn, _, raw in reader.messages():
            got += ma.loop_closures_from_array_msg(reader_store.deserialize_cdr(raw, conn.msgtype))
    assert len(got) == 3
    for g, s in zip(got, sent, strict=True):
        _assert_same_closure(g, s)


def test_register_is_idempotent_and_complete():
    store = get_typestore(Stores.ROS2_JAZZY)
    ma.register_loopgnn_types(store)
    ma.register_loopgnn_types(store)
    for name in ma.LOOPGNN_MESSAGE_NAMES:
        assert f"loopgnn_interfaces/msg/{name}" in store.types
    fields = [f for f in store.types[ma.LOOP_CLOSURE_TYPE].__dataclass_fields__ if f != "__msgtype__"]
    assert fields[:4] == ["header", "query_id", "match_id", "query_stamp"]


def test_invalid_closures_rejected():
    with pytest.raises(ValueError, match="query_id"):
        ma.loop_closure_to_msg(_closure(query_id=-1))
    with pytest.raises(ValueError, match="rigid"):
        ma.loop_closure_to_msg(LoopClosure(1, 0, 0, 0, T_query_match=np.full((4, 4), np.nan)))
    with pytest.raises(KeyError, match="register_loopgnn_types"):
        ma.loop_closure_to_msg(_closure(), factory=ma.TypestoreFactory(get_typestore(Stores.ROS2_JAZZY)))
