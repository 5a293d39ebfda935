"""Random projective warps: Calc's input is a keyframe seen from a slightly different viewpoint.

A warp moves each image corner by up to ``max_shift`` of the image size in x and y, independently, and maps
the image with the homography those corners define (OpenCV ``getPerspectiveTransform``); pixels from outside
the image repeat the border, as a crop of a larger view would show more scene rather than black.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["random_homography", "warp_image"]


def random_homography(
    rng: np.random.Generator, width: int, height: int, max_shift: float = 0.1
) -> npt.NDArray[np.float64]:
    """Return a 3 x 3 homography moving each corner by up to ``max_shift`` x (width, height).

    Raises:
        ValueError: if ``max_shift`` is outside [0, 0.25] (larger shifts can fold the image).
    """
    if not 0.0 <= max_shift <= 0.25:
        raise ValueError(f"max_shift must be in [0, 0.25], got {max_shift}")
    corners = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], dtype=np.float32)
    shift = rng.uniform(-max_shift, max_shift, size=(4, 2)) * np.array([width, height])
    moved = (corners + shift).astype(np.float32)
    return np.asarray(cv2.getPerspectiveTransform(corners, moved), dtype=np.float64)


def warp_image(image: npt.NDArray[np.uint8], homography: npt.NDArray[np.float64]) -> npt.NDArray[np.uint8]:
    """Return ``image`` mapped by ``homography`` (same size; borders replicated)."""
    h, w = image.shape[:2]
    warped = cv2.warpPerspective(
        image, homography, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return np.asarray(warped, dtype=np.uint8)
