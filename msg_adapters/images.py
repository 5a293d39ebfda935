"""Convert ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` to numpy arrays and back.

Decoded images follow the core convention: ``uint8`` RGB ``H x W x 3`` for colour encodings (alpha is
dropped, BGR is reordered), ``H x W`` for mono (``uint16`` for ``mono16``). ``max_pixels`` bounds what a
message may claim: a raw image's width x height is checked before its data is touched, a compressed image's
header (read by Pillow, without decoding) before OpenCV allocates the pixels.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import numpy.typing as npt

from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory
from msg_adapters.stamps import make_header

__all__ = [
    "SUPPORTED_ENCODINGS",
    "array_to_compressed_msg",
    "array_to_image_msg",
    "compressed_msg_to_array",
    "decode_image_msg",
    "image_msg_to_array",
]

#: encoding -> (channels, dtype) of the raw ``sensor_msgs/Image`` encodings understood here.
SUPPORTED_ENCODINGS: dict[str, tuple[int, str]] = {
    "mono8": (1, "u1"),
    "mono16": (1, "u2"),
    "rgb8": (3, "u1"),
    "bgr8": (3, "u1"),
    "rgba8": (4, "u1"),
    "bgra8": (4, "u1"),
}
_COMPRESSED_FORMATS = ("png", "jpeg", "jpg")


def _as_bytes(data: Any) -> npt.NDArray[np.uint8]:
    """Return the ``uint8[]`` field of a message (bytes, array.array, list or ndarray) as a flat array."""
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError):
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def _check_pixels(width: int, height: int, max_pixels: int, what: str) -> None:
    if max_pixels > 0 and width * height > max_pixels:
        raise MessageConversionError(
            f"{what} of {width}x{height} pixels is larger than the {max_pixels} pixels allowed"
        )


def image_msg_to_array(msg: Any, *, max_pixels: int = 0) -> np.ndarray:
    """Decode a ``sensor_msgs/Image`` into a numpy image (RGB uint8, or mono uint8/uint16).

    Honours ``step`` (row padding) and ``is_bigendian`` (for ``mono16``).

    Raises:
        MessageConversionError: on an unsupported encoding, a zero-size image or one of more than
            ``max_pixels`` (> 0) pixels, a ``step`` shorter than a row, or ``data`` shorter than
            ``step * height``.
    """
    encoding = str(msg.encoding)
    if encoding not in SUPPORTED_ENCODINGS:
        raise MessageConversionError(
            f"unsupported image encoding {encoding!r}: expected one of {', '.join(SUPPORTED_ENCODINGS)}"
        )
    channels, kind = SUPPORTED_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise MessageConversionError(f"{encoding} image has zero size ({width}x{height})")
    _check_pixels(width, height, max_pixels, f"{encoding} image")
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise MessageConversionError(
            f"{encoding} image step {step} is shorter than a row of {width} pixels ({row_bytes} bytes)"
        )
    data = _as_bytes(msg.data)
    if data.size < step * height:
        raise MessageConversionError(
            f"{encoding} image data is truncated: {data.size} bytes < step {step} x height {height}"
        )
    rows = data[: step * height].reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    pixels = pixels.astype(dtype.newbyteorder("="), copy=False)
    if channels == 1:
        return np.ascontiguousarray(pixels[:, :, 0])
    if encoding.startswith("bgr"):
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.ascontiguousarray(pixels[:, :, :3])


def array_to_image_msg(
    image: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str = "",
    encoding: str | None = None,
    factory: MessageFactory | None = None,
) -> Any:
    """Encode a numpy image as a ``sensor_msgs/Image``.

    Args:
        image: ``H x W`` uint8 (mono8) or uint16 (mono16), ``H x W x 3`` uint8 RGB, ``H x W x 4`` uint8 RGBA.
        stamp_ns: header stamp.
        frame_id: header frame id (the camera optical frame).
        encoding: target encoding; by default the natural one (mono8, mono16, rgb8, rgba8). ``bgr8`` and
            ``bgra8`` reorder the RGB(A) input.
        factory: message binding (rclpy by default).

    Raises:
        MessageConversionError: if the array shape or dtype does not fit the encoding.
    """
    image = np.asarray(image)
    channels = 1 if image.ndim == 2 else (image.shape[2] if image.ndim == 3 else 0)
    if encoding is None:
        natural = {1: "mono16" if image.dtype == np.uint16 else "mono8", 3: "rgb8", 4: "rgba8"}
        encoding = natural.get(channels, "")
    if encoding not in SUPPORTED_ENCODINGS:
        raise MessageConversionError(
            f"cannot encode image of shape {image.shape} as {encoding!r}: "
            f"expected one of {', '.join(SUPPORTED_ENCODINGS)}"
        )
    want_channels, kind = SUPPORTED_ENCODINGS[encoding]
    if channels != want_channels or image.dtype != np.dtype(kind) or image.size == 0:
        raise MessageConversionError(
            f"cannot encode {image.dtype} image of shape {image.shape} as {encoding}: needs "
            f"{want_channels} channel(s) of {np.dtype(kind)} and a non-zero size"
        )
    if encoding in ("bgr8", "bgra8"):
        image = np.concatenate([image[:, :, 2::-1], image[:, :, 3:]], axis=2)
    image = np.ascontiguousarray(image, dtype=np.dtype(kind).newbyteorder("<"))
    factory = resolve_factory(factory)
    height, width = image.shape[:2]
    return factory.make(
        "sensor_msgs/msg/Image",
        header=make_header(stamp_ns, frame_id, factory),
        height=int(height),
        width=int(width),
        encoding=encoding,
        is_bigendian=0,
        step=int(width * want_channels * image.dtype.itemsize),
        data=factory.byte_sequence(image.view(np.uint8).reshape(-1)),
    )


def _header_size(data: npt.NDArray[np.uint8]) -> tuple[int, int] | None:
    """Return ``(width, height)`` from a png/jpeg header without decoding it (None if Pillow cannot tell).

    Raises:
        MessageConversionError: if the header claims more pixels than Pillow's decompression-bomb limit.
    """
    from PIL import Image as PilImage

    try:
        with PilImage.open(io.BytesIO(data.tobytes())) as image:
            return int(image.size[0]), int(image.size[1])
    except PilImage.DecompressionBombError as exc:
        raise MessageConversionError(f"compressed image header claims a huge size: {exc}") from None
    except Exception:
        return None


def compressed_msg_to_array(msg: Any, *, max_pixels: int = 0) -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` (png or jpeg) into RGB uint8 or mono (uint8/uint16).

    Raises:
        MessageConversionError: if the format is neither png nor jpeg, the header claims more than
            ``max_pixels`` (> 0) pixels, or the data does not decode.
    """
    import cv2

    fmt = str(msg.format).lower()
    if not any(name in fmt for name in _COMPRESSED_FORMATS):
        raise MessageConversionError(
            f"unsupported compressed image format {msg.format!r}: expected png or jpeg"
        )
    data = _as_bytes(msg.data)
    if data.size == 0:
        raise MessageConversionError(f"compressed image ({msg.format!r}) has no data")
    if max_pixels > 0:
        size = _header_size(data)
        if size is not None:
            _check_pixels(size[0], size[1], max_pixels, f"compressed image ({msg.format!r})")
    try:
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header over OpenCV's own pixel limit
        raise MessageConversionError(
            f"compressed image data ({data.size} bytes) does not decode: {exc}"
        ) from None
    if decoded is None or decoded.size == 0:
        raise MessageConversionError(
            f"compressed image data ({data.size} bytes, {msg.format!r}) does not decode"
        )
    _check_pixels(decoded.shape[1], decoded.shape[0], max_pixels, f"compressed image ({msg.format!r})")
    if decoded.ndim == 3 and decoded.shape[2] == 1:
        decoded = decoded[:, :, 0]
    if decoded.ndim == 3:
        decoded = decoded[:, :, 2::-1]  # OpenCV decodes to BGR(A): return RGB
        if decoded.dtype != np.uint8:
            decoded = (decoded // 257).astype(np.uint8)
    return np.ascontiguousarray(decoded)


def array_to_compressed_msg(
    image: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str = "",
    fmt: str = "png",
    jpeg_quality: int = 95,
    factory: MessageFactory | None = None,
) -> Any:
    """Encode a numpy image (RGB uint8 or mono uint8/uint16) as a ``sensor_msgs/CompressedImage``.

    The ``format`` field follows image_transport: ``"rgb8; png compressed bgr8"`` and the like.

    Raises:
        MessageConversionError: on an unsupported format or image, or if encoding fails.
    """
    import cv2

    image = np.asarray(image)
    fmt = fmt.lower()
    if fmt not in _COMPRESSED_FORMATS:
        raise MessageConversionError(f"unsupported compression {fmt!r}: expected png or jpeg")
    if image.ndim == 2 and image.dtype in (np.uint8, np.uint16):
        source = "mono16" if image.dtype == np.uint16 else "mono8"
        bgr, target = image, source
    elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        source, target, bgr = "rgb8", "bgr8", np.ascontiguousarray(image[:, :, ::-1])
    else:
        raise MessageConversionError(
            f"cannot compress {image.dtype} image of shape {image.shape}: expected H x W (uint8/uint16) "
            "or H x W x 3 uint8 RGB"
        )
    if image.size == 0:
        raise MessageConversionError("cannot compress a zero-size image")
    if fmt != "png" and image.dtype == np.uint16:
        raise MessageConversionError("jpeg cannot hold 16-bit images: use png")
    ext = ".png" if fmt == "png" else ".jpg"
    params = [] if fmt == "png" else [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    ok, buffer = cv2.imencode(ext, bgr, params)
    if not ok:
        raise MessageConversionError(f"OpenCV failed to encode a {image.shape} image as {fmt}")
    factory = resolve_factory(factory)
    name = "png" if fmt == "png" else "jpeg"
    return factory.make(
        "sensor_msgs/msg/CompressedImage",
        header=make_header(stamp_ns, frame_id, factory),
        format=f"{source}; {name} compressed {target}",
        data=factory.byte_sequence(np.asarray(buffer, dtype=np.uint8).reshape(-1)),
    )


def decode_image_msg(msg: Any, *, max_pixels: int = 0) -> np.ndarray:
    """Decode either image message type: CompressedImage if it has ``format``, else Image.

    Raises:
        MessageConversionError: as :func:`compressed_msg_to_array` or :func:`image_msg_to_array`.
    """
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        return compressed_msg_to_array(msg, max_pixels=max_pixels)
    return image_msg_to_array(msg, max_pixels=max_pixels)
