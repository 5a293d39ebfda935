"""Image preparation: blank the vehicle hood, convert to RGB and resize for the extractor."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["prepare_image", "to_gray"]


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
    """Blank rows at or below ``valid_rows``, convert to RGB and resize to ``width x height``.

    Args:
        image: ``H x W x 3`` RGB, ``H x W x 4`` RGBA, ``H x W`` or ``H x W x 1`` mono; uint8 or uint16
            (scaled to 8 bit) or float in [0, 1].
        width: output width in pixels.
        height: output height in pixels.
        valid_rows: rows ``>= valid_rows`` (raw image coordinates) are set to 0 (e.g. the vehicle hood);
            ``None`` keeps every row.

    Returns:
        ``height x width x 3`` uint8 RGB image. Intrinsics after it: ``intrinsics.scaled(width, height)``.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ValueError(f"expected an H x W mono or H x W x 3 RGB image, got shape {arr.shape}")
    if width <= 0 or height <= 0:
        raise ValueError(f"output size must be positive, got {width} x {height}")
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
