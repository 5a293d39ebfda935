import numpy as np
import pytest

from loopgnn_ros.core.image import prepare_image, to_gray
from loopgnn_ros.core.types import CameraIntrinsics


def test_blanks_hood_rows_and_resizes():
    raw = np.full((544, 1024, 3), 200, np.uint8)
    out = prepare_image(raw, 512, 512, valid_rows=464)
    assert out.shape == (512, 512, 3) and out.dtype == np.uint8
    # rows >= 464 of 544 map to output rows >= 464 * 512 / 544 = 436.7
    assert np.all(out[440:] == 0)
    assert np.all(out[:435] == 200)
    assert raw.min() == 200  # input untouched


def test_mono_uint16_scaled_to_rgb():
    raw = np.full((60, 80), 40000, np.uint16)
    out = prepare_image(raw, 40, 30)
    assert out.shape == (30, 40, 3)
    assert np.all(out == 40000 >> 8)


def test_no_valid_rows_keeps_all_and_same_size_is_copy():
    raw = np.random.default_rng(0).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    out = prepare_image(raw, 48, 32)
    np.testing.assert_array_equal(out, raw)
    out[0, 0] = 0
    assert out is not raw


def test_resize_matches_scaled_intrinsics():
    # a bright dot at the principal point stays at the scaled principal point
    k = CameraIntrinsics(fx=500, fy=500, cx=511.5, cy=271.5, width=1024, height=544)
    raw = np.zeros((544, 1024, 3), np.uint8)
    raw[268:276, 508:516] = 255
    out = prepare_image(raw, 512, 512)
    ks = k.scaled(512, 512)
    ys, xs = np.nonzero(out[..., 0])
    w = out[ys, xs, 0].astype(float)
    assert abs(np.average(xs, weights=w) - ks.cx) < 1.0
    assert abs(np.average(ys, weights=w) - ks.cy) < 1.0


def test_rejects_bad_shape():
    with pytest.raises(ValueError, match="image"):
        prepare_image(np.zeros((4, 4, 5), np.uint8))


def test_to_gray():
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 1] = 255
    gray = to_gray(rgb)
    assert gray.shape == (4, 4) and gray.dtype == np.uint8
    assert 140 < int(gray[0, 0]) < 160  # 0.587 * 255


def test_prepared_size_keeps_aspect_on_the_stride():
    from loopgnn_ros.core.image import STRIDE, prepared_size

    assert STRIDE == 32
    assert prepared_size(1024, 544, 512, 512) == (512, 512)  # both given: exactly, as before
    assert prepared_size(1024, 544, 512, 0) == (512, 288)  # 272 lies half way between 256 and 288: up
    assert prepared_size(1024, 544, 0, 256) == (480, 256)  # 481.9 -> 480
    assert prepared_size(1232, 1616, 0, 512) == (384, 512)  # NCLT portrait: 390.3 -> 384
    assert prepared_size(1232, 1616, 512, 0) == (512, 672)  # 671.6 -> 672
    assert prepared_size(752, 480, 512, 0) == (512, 320)  # EuRoC: 326.8 -> 320
    assert prepared_size(4000, 100, 512, 0) == (512, 32)  # never below one stride
    for bad in ((0, 0), (-1, 512), (512, -1)):
        with pytest.raises(ValueError, match="output size"):
            prepared_size(1024, 544, *bad)
    with pytest.raises(ValueError, match="image size"):
        prepared_size(0, 544, 512, 0)


def test_aspect_preserving_resize_with_scaled_intrinsics():
    from loopgnn_ros.core.image import prepared_intrinsics

    # TD2's camera: fx = fy = 477.6, principal point at the centre of 1024 x 544
    raw_k = CameraIntrinsics(fx=477.6, fy=477.6, cx=512.0, cy=272.0, width=1024, height=544)
    k = prepared_intrinsics(raw_k, 512, 0)
    assert (k.width, k.height) == (512, 288)
    assert k.fx == pytest.approx(238.8) and k.cx == pytest.approx(256.0)  # x factor 1/2
    assert k.fy == pytest.approx(477.6 * 288 / 544) and k.cy == pytest.approx(144.0)  # y factor 288/544
    assert prepared_intrinsics(raw_k, 512, 512) == raw_k.scaled(512, 512)  # exact sizes unchanged
    # a 3-D point projects through the prepared K onto the same content of the prepared image
    point = np.array([1.5, -0.6, 6.0])
    u, v = raw_k.matrix[:2] @ (point / point[2])
    raw = np.zeros((544, 1024, 3), np.uint8)
    raw[round(v) - 4 : round(v) + 4, round(u) - 4 : round(u) + 4] = 255
    out = prepare_image(raw, 512, 0)
    assert out.shape == (288, 512, 3)
    ys, xs = np.nonzero(out[..., 0])
    weights = out[ys, xs, 0].astype(float)
    up, vp = k.matrix[:2] @ (point / point[2])
    assert abs(np.average(xs, weights=weights) - up) < 1.0
    assert abs(np.average(ys, weights=weights) - vp) < 1.0


def test_detector_config_image_size_zero_means_aspect():
    from loopgnn_ros.core.detector import DetectorConfig

    assert DetectorConfig(image_height=0).image_height == 0
    assert DetectorConfig(image_width=0).image_width == 0
    for sides in ((0, 0), (16, 512), (512, 31)):
        with pytest.raises(ValueError):
            DetectorConfig(image_width=sides[0], image_height=sides[1])
