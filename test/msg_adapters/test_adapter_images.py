import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

import msg_adapters as ma

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, (6, 5, 3), dtype=np.uint8)
MONO = RNG.integers(0, 256, (6, 5), dtype=np.uint8)
MONO16 = RNG.integers(0, 65536, (6, 5), dtype=np.uint16)
RGBA = RNG.integers(0, 256, (6, 5, 4), dtype=np.uint8)


@pytest.fixture(params=["rclpy", "rosbags"])
def factory(request):
    return ma.RclpyFactory() if request.param == "rclpy" else ma.TypestoreFactory(TYPESTORE)


def _raw_msg(encoding, data, height, width, step, *, bigendian=0):
    return TYPESTORE.types["sensor_msgs/msg/Image"](
        header=ma.make_header(0, "cam", ma.TypestoreFactory(TYPESTORE)),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=bigendian,
        step=step,
        data=np.frombuffer(bytes(data), dtype=np.uint8),
    )


@pytest.mark.parametrize(
    ("image", "encoding", "expected"),
    [
        (RGB, "rgb8", RGB),
        (RGB, "bgr8", RGB),
        (MONO, "mono8", MONO),
        (MONO16, "mono16", MONO16),
        (RGBA, "rgba8", RGBA[:, :, :3]),
        (RGBA, "bgra8", RGBA[:, :, :3]),
    ],
)
def test_image_round_trip(factory, image, encoding, expected):
    msg = ma.array_to_image_msg(image, stamp_ns=42, frame_id="cam", encoding=encoding, factory=factory)
    assert msg.encoding == encoding
    assert (msg.height, msg.width) == image.shape[:2]
    assert ma.stamp_to_ns(msg.header.stamp) == 42
    decoded = ma.image_msg_to_array(msg)
    assert decoded.dtype == expected.dtype
    np.testing.assert_array_equal(decoded, expected)


def test_bgr8_bytes_are_in_bgr_order():
    msg = ma.array_to_image_msg(RGB, stamp_ns=0, encoding="bgr8")
    first_pixel = bytes(msg.data[:3])
    assert first_pixel == bytes(RGB[0, 0, ::-1])


def test_step_padding_is_skipped():
    padded = np.zeros((6, 20), dtype=np.uint8)
    padded[:, :15] = RGB.reshape(6, 15)
    decoded = ma.image_msg_to_array(_raw_msg("rgb8", padded.tobytes(), 6, 5, 20))
    np.testing.assert_array_equal(decoded, RGB)


def test_mono16_big_endian():
    decoded = ma.image_msg_to_array(_raw_msg("mono16", MONO16.astype(">u2").tobytes(), 6, 5, 10, bigendian=1))
    np.testing.assert_array_equal(decoded, MONO16)
    little = ma.image_msg_to_array(_raw_msg("mono16", MONO16.astype("<u2").tobytes(), 6, 5, 10))
    np.testing.assert_array_equal(little, MONO16)


def test_rclpy_serialised_image_round_trip():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    msg = ma.array_to_image_msg(RGB, stamp_ns=7, frame_id="cam")
    back = deserialize_message(serialize_message(msg), Image)
    np.testing.assert_array_equal(ma.image_msg_to_array(back), RGB)


def test_rosbags_serialised_image_round_trip():
    msg = ma.array_to_image_msg(MONO16, stamp_ns=7, factory=ma.TypestoreFactory(TYPESTORE))
    raw = TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Image")
    back = TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(ma.image_msg_to_array(back), MONO16)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"encoding": "yuv422", "data": b"\0" * 60, "height": 6, "width": 5, "step": 10}, "yuv422"),
        ({"encoding": "rgb8", "data": b"", "height": 0, "width": 5, "step": 15}, "zero size"),
        ({"encoding": "rgb8", "data": b"\0" * 80, "height": 6, "width": 5, "step": 14}, "step 14"),
        ({"encoding": "rgb8", "data": b"\0" * 80, "height": 6, "width": 5, "step": 15}, "truncated"),
    ],
)
def test_bad_image_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ma.image_msg_to_array(_raw_msg(**kwargs))


def test_unencodable_array_rejected():
    with pytest.raises(ma.MessageConversionError, match="rgb8"):
        ma.array_to_image_msg(MONO, stamp_ns=0, encoding="rgb8")
    with pytest.raises(ValueError, match="float32"):
        ma.array_to_image_msg(RGB.astype(np.float32), stamp_ns=0)


@pytest.mark.parametrize("image", [RGB, MONO, MONO16])
def test_png_round_trip_is_lossless(factory, image):
    msg = ma.array_to_compressed_msg(image, stamp_ns=3, frame_id="cam", fmt="png", factory=factory)
    assert "png" in msg.format
    decoded = ma.compressed_msg_to_array(msg)
    assert decoded.dtype == image.dtype
    np.testing.assert_array_equal(decoded, image)
    np.testing.assert_array_equal(ma.decode_image_msg(msg), image)


def test_jpeg_round_trip_keeps_colour_order(factory):
    image = np.zeros((16, 16, 3), dtype=np.uint8)
    image[..., 0] = 200  # pure red: a channel swap would show up as blue
    msg = ma.array_to_compressed_msg(image, stamp_ns=3, fmt="jpeg", factory=factory)
    decoded = ma.compressed_msg_to_array(msg)
    assert decoded.shape == image.shape
    assert np.abs(decoded.astype(int) - image).max() <= 3


def test_bad_compressed_rejected():
    make = TYPESTORE.types["sensor_msgs/msg/CompressedImage"]
    header = ma.make_header(0, "cam", ma.TypestoreFactory(TYPESTORE))
    with pytest.raises(ValueError, match="tiff"):
        ma.compressed_msg_to_array(make(header=header, format="tiff", data=np.zeros(4, np.uint8)))
    with pytest.raises(ValueError, match="no data"):
        ma.compressed_msg_to_array(make(header=header, format="png", data=np.zeros(0, np.uint8)))
    with pytest.raises(ValueError, match="does not decode"):
        ma.compressed_msg_to_array(make(header=header, format="jpeg", data=np.arange(50, dtype=np.uint8)))
