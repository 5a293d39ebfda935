import numpy as np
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


def test_restamp_cdr_header_sets_only_zero_stamps() -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    factory = ma.TypestoreFactory(store)
    image = np.arange(18, dtype=np.uint8).reshape(2, 3, 3)
    zero = store.serialize_cdr(
        ma.array_to_image_msg(image, stamp_ns=0, frame_id="camera", factory=factory), _IMG
    )
    stamped = ma.restamp_cdr_header(zero, 1_326_000_000_123_456_789)
    msg = store.deserialize_cdr(stamped, _IMG)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (
        1_326_000_000,
        123_456_789,
        "camera",
    )
    assert msg.width == 3 and bytes(msg.data) == bytes(image.tobytes())
    assert ma.restamp_cdr_header(stamped, 5) == stamped  # a stamp already there stays
    with pytest.raises(ma.MessageConversionError, match="CDR"):
        ma.restamp_cdr_header(b"\x07\x07\x00\x00" + bytes(8), 5)


_IMG = "sensor_msgs/msg/Image"
