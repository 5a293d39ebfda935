"""HOG of grayscale keyframes at the whole-image input size: Calc's reconstruction target.

Dalal-Triggs HOG over the whole 160 x 120 image, batched in numpy (OpenCV 5 moved ``HOGDescriptor`` out
of the main package): centred [-1, 0, 1] gradients, 9 unsigned orientation bins over 0-180 degrees with
linear vote interpolation between neighbouring bins, 8 x 8 pixel cells, 2 x 2 cell blocks at a stride of
one cell (19 x 14 blocks) and L2-Hys block normalisation (clip at 0.2): 9576 values per image.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from loopgnn_ros.learn.image_sets import INPUT_SIZE

__all__ = ["HOG_BINS", "HOG_BLOCKS", "HOG_CELL", "HOG_DIM", "hog_descriptors"]

HOG_BINS = 9
HOG_CELL = 8
#: blocks across and down the image (width, height): one fewer than the cells
HOG_BLOCKS = (INPUT_SIZE[0] // HOG_CELL - 1, INPUT_SIZE[1] // HOG_CELL - 1)
HOG_DIM = HOG_BLOCKS[0] * HOG_BLOCKS[1] * 4 * HOG_BINS
_CLIP = 0.2
_EPS = 1e-6


def _cell_histograms(grays: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Return ``N x cells_y x cells_x x bins`` magnitude-weighted orientation histograms."""
    n, h, w = grays.shape
    gx = np.zeros_like(grays)
    gy = np.zeros_like(grays)
    gx[:, :, 1:-1] = grays[:, :, 2:] - grays[:, :, :-2]
    gy[:, 1:-1, :] = grays[:, 2:, :] - grays[:, :-2, :]
    magnitude = np.hypot(gx, gy)
    angle = np.rad2deg(np.arctan2(gy, gx)) % 180.0  # unsigned orientation
    position = angle / (180.0 / HOG_BINS) - 0.5  # bin centres at 10, 30, ... 170 degrees
    lower = np.floor(position).astype(np.int64)
    upper_weight = (position - lower).astype(np.float32)
    cells_y, cells_x = h // HOG_CELL, w // HOG_CELL
    hist = np.zeros((n, cells_y, cells_x, HOG_BINS), dtype=np.float32)
    cell_y = (np.arange(h) // HOG_CELL)[None, :, None].repeat(n, 0).repeat(w, 2)
    cell_x = (np.arange(w) // HOG_CELL)[None, None, :].repeat(n, 0).repeat(h, 1)
    image = np.arange(n)[:, None, None].repeat(h, 1).repeat(w, 2)
    for bins, weight in ((lower % HOG_BINS, 1.0 - upper_weight), ((lower + 1) % HOG_BINS, upper_weight)):
        np.add.at(hist, (image, cell_y, cell_x, bins), magnitude * weight)
    return hist


def hog_descriptors(grays: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """Return ``N x HOG_DIM`` HOG values of ``N x 120 x 160`` uint8 grayscale images (one image: 1 x ...).

    Raises:
        ValueError: if the images are not ``N x 120 x 160`` uint8.
    """
    arr = np.asarray(grays)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[1:] != (INPUT_SIZE[1], INPUT_SIZE[0]):
        raise ValueError(
            f"expected N x {INPUT_SIZE[1]} x {INPUT_SIZE[0]} uint8 images, got {arr.dtype} {arr.shape}"
        )
    hist = _cell_histograms(arr.astype(np.float32) / 255.0)
    blocks = np.concatenate(  # N x blocks_y x blocks_x x (2 x 2 x bins), cells row-major within a block
        [hist[:, :-1, :-1], hist[:, :-1, 1:], hist[:, 1:, :-1], hist[:, 1:, 1:]], axis=3
    )
    blocks /= np.sqrt((blocks**2).sum(axis=3, keepdims=True) + _EPS**2)
    np.minimum(blocks, _CLIP, out=blocks)
    blocks /= np.sqrt((blocks**2).sum(axis=3, keepdims=True) + _EPS**2)
    return blocks.reshape(len(arr), HOG_DIM).astype(np.float32)
