import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(params=["rclpy", "rosbags"])
def factory(request):
    return ma.RclpyFactory() if request.param == "rclpy" else ma.TypestoreFactory(TYPESTORE)


@pytest.mark.parametrize(
    ("stamp_ns", "sec", "nanosec"),
    [(0, 0, 0), (1, 0, 1), (1_700_000_000_123_456_789, 1_700_000_000, 123_456_789), (-1, -1, 999_999_999)],
)
def test_stamp_round_trip(factory, stamp_ns, sec, nanosec):
    stamp = ma.ns_to_stamp(stamp_ns, factory)
    assert (stamp.sec, stamp.nanosec) == (sec, nanosec)
    assert ma.stamp_to_ns(stamp) == stamp_ns


def test_header_carries_stamp_and_frame(factory):
    header = ma.make_header(5_000_000_007, "camera", factory)
    assert header.frame_id == "camera"
    assert ma.stamp_to_ns(header.stamp) == 5_000_000_007


def test_stamp_out_of_range_rejected():
    with pytest.raises(ValueError, match="int32"):
        ma.ns_to_stamp(2**31 * 1_000_000_000)


def test_invalid_nanosec_rejected():
    stamp = TYPESTORE.types["builtin_interfaces/msg/Time"](sec=1, nanosec=1_000_000_000)
    with pytest.raises(ValueError, match="nanosec"):
        ma.stamp_to_ns(stamp)
