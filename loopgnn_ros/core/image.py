"""Image preparation: blank the vehicle hood, convert to RGB and resize for the extractor.

The prepared size is ``width x height``; a 0 takes that side from the camera's aspect ratio, rounded to the
nearest multiple of `STRIDE` (XFeat's network stride: it would otherwise resample the image once more), e.g.
TD2's 1024 x 544 at ``512 x 0`` is 512 x 288 (544 / 2 = 272 lies half way, rounded up). One rule for the node
and the offline readers: `prepared_size` for the size, `prepared_intrinsics` for the camera after it.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import CameraIntrinsics

__all__ = ["STRIDE", "prepare_image", "prepared_intrinsics", "prepared_size", "to_gray"]

#: a side taken from the aspect ratio is a multiple of this (XFeat's ``preprocess_tensor`` floors to 32)
STRIDE = 32


def prepared_size(raw_width: int, raw_height: int, width: int, height: int) -> tuple[int, int]:
    """Return the ``(width, height)`` a ``raw_width x raw_height`` image is prepared at.

    Args:
        raw_width: width of the camera image.
        raw_height: height of the camera image.
        width: requested width; 0 follows the aspect ratio (nearest multiple of `STRIDE`, half way
            rounds up, at least `STRIDE`). Both sides given: exactly that size (stretching if need be).
        height: requested height; 0 follows the aspect ratio, as for ``width``.

    Raises:
        ValueError: if a size is negative, both requested sides are 0, or the raw size is not positive.
    """
    if raw_width <= 0 or raw_height <= 0:
        raise ValueError(f"image size must be positive, got {raw_width} x {raw_height}")
    if width < 0 or height < 0 or (width == 0 and height == 0):
        raise ValueError(f"output size must be positive (one side may be 0), got {width} x {height}")
    if width and height:
        return width, height
    if height == 0:
        return width, _stride_multiple(width * raw_height / raw_width)
    return _stride_multiple(height * raw_width / raw_height), height


def _stride_multiple(value: float) -> int:
    """Return the multiple of `STRIDE` nearest ``value`` (half way rounds up), at least `STRIDE`."""
    return max(STRIDE, STRIDE * int(value / STRIDE + 0.5))


def prepared_intrinsics(raw: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """Return the intrinsics of ``raw``'s images prepared at ``width x height`` (a 0: see `prepared_size`)."""
    return raw.scaled(*prepared_size(raw.width, raw.height, width, height))


def _to_uint8(image: np.ndarray) -> npt.NDArray[np.uint8]:
    """Return ``image`` as uint8, scaling 16-bit data down to 8 bit."""
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    if np.issubdtype(image.dtype, np.floating):
        scale = 255.0 if float(np.nanmax(image, initial=0.0)) <= 1.0 else 1.0
        return np.clip(np.nan_to_num(image) * scale, 0, 255).astype(np.uint8)
    raise ValueError(f"unsupported image dtype {image.dtype}: expected uint8, uint16 or float")


def prepare_image(
    image: np.ndarray, width: int = 512, height: int = 512, valid_rows: int | None = None
) -> npt.NDArray[np.uint8]:
    """Blank rows at or below ``valid_rows``, convert to RGB and resize to `prepared_size`.

    Args:
        image: ``H x W x 3`` RGB, ``H x W x 4`` RGBA, ``H x W`` or ``H x W x 1`` mono; uint8 or uint16
            (scaled to 8 bit) or float in [0, 1].
        width: output width in pixels (0: from the aspect ratio and ``height``).
        height: output height in pixels (0: from the aspect ratio and ``width``).
        valid_rows: rows ``>= valid_rows`` (raw image coordinates) are set to 0 (e.g. the vehicle hood);
            ``None`` keeps every row.

    Returns:
        uint8 RGB image of `prepared_size`; the intrinsics after it: `prepared_intrinsics`.

    Raises:
        ValueError: for an unsupported shape or dtype, or a size `prepared_size` refuses.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ValueError(f"expected an H x W mono or H x W x 3 RGB image, got shape {arr.shape}")
    width, height = prepared_size(arr.shape[1], arr.shape[0], width, height)
    arr = _to_uint8(arr)
    if arr.ndim == 2:
        rgb = cv2.cvtColor(arr, cv2.COLOR_GRAY2RGB)
    elif arr.shape[2] == 4:
        rgb = cv2.cvtColor(arr, cv2.COLOR_RGBA2RGB)
    else:
        rgb = np.array(arr, copy=True)
    if valid_rows is not None and valid_rows < rgb.shape[0]:
        rgb[max(valid_rows, 0) :] = 0
    if rgb.shape[1] != width or rgb.shape[0] != height:
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb, dtype=np.uint8)


def to_gray(image: np.ndarray) -> npt.NDArray[np.uint8]:
    """Return a uint8 grayscale copy of an RGB (or already mono) image."""
    arr = _to_uint8(np.asarray(image))
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        return np.ascontiguousarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 3:
        return np.asarray(cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
    if arr.ndim == 3 and arr.shape[2] == 4:
        return np.asarray(cv2.cvtColor(arr, cv2.COLOR_RGBA2GRAY), dtype=np.uint8)
    raise ValueError(f"expected an H x W or H x W x 3 image, got shape {arr.shape}")
