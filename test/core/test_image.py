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
