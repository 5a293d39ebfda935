"""How an image folder is prepared: its size, and whether a dark lens rim is filled (`RIM_MASKS`).

The size is written on the command line as ``--image-size``: ``native`` (the files' own size), ``N`` (the
long side scaled to N pixels, the aspect ratio kept: the default, ``512``) or ``WxH`` (exactly, stretching
when the aspect ratio differs: ``512x512`` is how image folders were prepared before, and how bags are). The
intrinsics of the prepared image are ``CameraIntrinsics.scaled(*size.resolve(w, h))``: both axes keep the
files' scale when the aspect ratio is kept.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["DEFAULT_IMAGE_SIZE", "RIM_MASKS", "ImageSize"]

#: ``rim_mask`` of an image folder: ``auto`` fills a dark lens border when one is found
#: (`loopgnn_ros.data.lens_rim`), ``off`` never does
RIM_MASKS = ("auto", "off")


@dataclass(frozen=True)
class ImageSize:
    """How an image folder is sized for the extractor (see the module docstring).

    Attributes:
        long_side: scale the long side to this many pixels, keeping the aspect ratio (None: see below).
        width, height: exact output size (both set, ``long_side`` None); all three None = native size.
    """

    long_side: int | None = 512
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        exact = (self.width is None) == (self.height is None)
        if not exact or (self.long_side is not None and self.width is not None):
            raise ValueError("give a long side, or a width and a height, or nothing (native size)")
        for value in (self.long_side, self.width, self.height):
            if value is not None and not 16 <= value <= 8192:
                raise ValueError(f"image size must be 16-8192 px, got {value}")

    @classmethod
    def parse(cls, text: str) -> ImageSize:
        """Read ``native``, ``N`` (long side) or ``WxH``.

        Raises:
            ValueError: for any other text or a size out of 16-8192 px.
        """
        value = text.strip().lower()
        if value == "native":
            return cls(long_side=None)
        if re.fullmatch(r"\d+", value):
            return cls(long_side=int(value))
        match = re.fullmatch(r"(\d+)\s*x\s*(\d+)", value)
        if match:
            return cls(long_side=None, width=int(match.group(1)), height=int(match.group(2)))
        raise ValueError(f"image size must be 'native', a long side N or WxH, got {text!r}")

    @property
    def keeps_aspect(self) -> bool:
        """Return True unless the size is an exact ``WxH`` (which may stretch)."""
        return self.width is None

    def resolve(self, width: int, height: int) -> tuple[int, int]:
        """Return the prepared ``(width, height)`` of a ``width x height`` image."""
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width} x {height}")
        if self.width is not None and self.height is not None:
            return self.width, self.height
        if self.long_side is None:
            return width, height
        scale = self.long_side / max(width, height)
        return max(1, round(width * scale)), max(1, round(height * scale))

    def __str__(self) -> str:
        """Return the command-line form (``native``, ``N`` or ``WxH``)."""
        if self.width is not None:
            return f"{self.width}x{self.height}"
        return "native" if self.long_side is None else str(self.long_side)


#: image folders without a dataset config: long side 512 px, the scale the shipped weights were trained at
DEFAULT_IMAGE_SIZE = ImageSize(long_side=512)
