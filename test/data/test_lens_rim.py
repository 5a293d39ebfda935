"""Finding a fisheye-like lens's dark rim from the frames alone, and filling it (``data.lens_rim``)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fisheye_frames import CENTRE, RADIUS, fisheye_frames, texture

from loopgnn_ros.data.lens_rim import detect_lens_circle, fill_outside


def test_the_circle_of_a_dark_lens_rim_is_found() -> None:
    circle = detect_lens_circle(fisheye_frames(16))
    assert circle is not None
    assert (circle.cx, circle.cy) == pytest.approx(CENTRE, abs=1.0)
    assert circle.radius == pytest.approx(RADIUS, abs=1.0)
    # the kept disk ends inside the blurred edge, so no pixel of the rim (r > RADIUS) is kept
    assert 0.75 * RADIUS <= circle.keep_radius <= RADIUS
    assert (circle.width, circle.height) == (160, 120)
    assert circle.kept_fraction() == pytest.approx(np.pi * circle.keep_radius**2 / (160 * 120), abs=0.08)


def test_ordinary_frames_have_no_rim() -> None:
    rng = np.random.default_rng(1)
    plain = [texture(rng, 120, 160) for _ in range(16)]
    assert detect_lens_circle(plain) is None
    # a strongly vignetted ordinary lens (40 % in the corners) is a gradual falloff, not a border
    yy, xx = np.mgrid[:120, :160]
    falloff = 1.0 - 0.6 * (np.hypot(xx - 80, yy - 60) / 100.0) ** 2
    vignetted = [np.clip(f * falloff[:, :, None], 0, 255).astype(np.uint8) for f in plain]
    assert detect_lens_circle(vignetted) is None
    assert detect_lens_circle([]) is None
    assert detect_lens_circle([plain[0], plain[1][:100]]) is None  # frames of two sizes


def _gradient(image: np.ndarray) -> np.ndarray:
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return np.asarray(np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)))


def test_fill_leaves_the_image_and_removes_the_static_rim() -> None:
    frames = fisheye_frames(16)
    circle = detect_lens_circle(frames)
    assert circle is not None
    keep = circle.mask()
    a, b = fill_outside(frames[0], circle), fill_outside(frames[1], circle)
    assert a.shape == frames[0].shape and a.dtype == np.uint8
    assert np.array_equal(a[keep], frames[0][keep])  # the image itself is untouched
    outside = ~keep
    yy, xx = np.mgrid[:120, :160]
    rim = np.hypot(xx - CENTRE[0], yy - CENTRE[1]) > RADIUS + 5
    assert np.array_equal(frames[0][rim], frames[1][rim])  # the rim is the same in both frames ...
    assert np.abs(a[outside].astype(int) - b[outside].astype(int)).mean() > 5.0  # ... the fill is not
    # no edge left outside: the bright lens edge and the dark step are gone
    grad_raw, grad_filled = _gradient(frames[0]), _gradient(a)
    band = outside & ~cv2.dilate(keep.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert grad_raw[band].max() > 100.0
    assert grad_filled[band].max() < 0.25 * grad_raw[band].max()
    # a frame of another size is returned as it is
    small = frames[0][:100]
    assert np.array_equal(fill_outside(small, circle), small)
