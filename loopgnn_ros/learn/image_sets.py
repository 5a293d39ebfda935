"""Training images for the whole-image baselines (``calc``, ``loopcnn``): keyframes at a small size.

An :class:`ImageSet` holds the keyframes of one sequence as ``N x H x W x 3`` uint8 RGB at the networks'
input size (:data:`INPUT_SIZE`, width x height), with their ground-truth positions (NaN when a sequence
has none). They come from synthetic worlds (the keyframes ``loopgnn train --synthetic`` labels) or from any
``load_sequence`` input (bags, keyframe folders, image folders), optionally cached as ``.npz``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from loopgnn_ros.data.sources import SourceSpec

__all__ = ["INPUT_SIZE", "ImageSet", "resize_for_network", "sequence_image_set", "synthetic_image_set"]

_LOG = logging.getLogger(__name__)

#: the whole-image networks' input (width, height): Calc's 160 x 120
INPUT_SIZE = (160, 120)


def resize_for_network(image: np.ndarray, size: tuple[int, int] = INPUT_SIZE) -> npt.NDArray[np.uint8]:
    """Return a prepared keyframe (``H x W x 3`` or ``H x W`` uint8) as ``size`` (w, h) RGB uint8."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {arr.dtype}")
    if arr.ndim == 2:
        arr = cv2.cvtColor(arr, cv2.COLOR_GRAY2RGB)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected an H x W x 3 RGB image, got shape {arr.shape}")
    return np.ascontiguousarray(cv2.resize(arr, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)


@dataclass
class ImageSet:
    """The keyframes of one sequence at the networks' input size.

    Attributes:
        name: sequence name.
        images: ``N x H x W x 3`` uint8 RGB.
        positions: ``N x 3`` ground-truth positions (NaN rows: unknown).
    """

    name: str
    images: npt.NDArray[np.uint8]
    positions: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.images.ndim != 4 or self.images.shape[3] != 3:
            raise ValueError(f"images must be N x H x W x 3, got {self.images.shape}")
        if self.positions.shape != (len(self.images), 3):
            raise ValueError(f"positions must be {len(self.images)} x 3, got {self.positions.shape}")

    def __len__(self) -> int:
        """Return the number of keyframes."""
        return len(self.images)

    @classmethod
    def from_frames(
        cls,
        name: str,
        frames: Iterable[tuple[np.ndarray, np.ndarray | None]],
        size: tuple[int, int] = INPUT_SIZE,
    ) -> ImageSet:
        """Build the set from ``(prepared image, 4 x 4 ground-truth pose or None)`` pairs."""
        images, positions = [], []
        for image, pose in frames:
            images.append(resize_for_network(image, size))
            position = np.full(3, np.nan) if pose is None else np.asarray(pose, dtype=np.float64)[:3, 3]
            positions.append(position)
        w, h = size
        stack = np.stack(images) if images else np.zeros((0, h, w, 3), dtype=np.uint8)
        return cls(name, stack, np.asarray(positions, dtype=np.float64).reshape(-1, 3))

    def save(self, path: Path) -> None:
        """Write the set to ``path`` (``.npz``)."""
        np.savez_compressed(path, name=np.array(self.name), images=self.images, positions=self.positions)

    @classmethod
    def load(cls, path: Path) -> ImageSet:
        """Read a set written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            return cls(str(data["name"]), data["images"], data["positions"])


def _cached(path: Path | None, build: Iterable[ImageSet]) -> ImageSet:
    if path is not None and path.is_file():
        _LOG.info("using cached images %s", path)
        return ImageSet.load(path)
    image_set = next(iter(build))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        image_set.save(path)
    return image_set


def synthetic_image_set(
    dataset: str,
    seed: int,
    split: str,
    n_frames: int,
    *,
    cache_dir: Path | None = None,
    aliasing: str | None = None,
    keyframe_distance_m: float | None = None,
) -> ImageSet:
    """Return the keyframes of a synthetic world, the ones ``loopgnn train --synthetic`` selects."""
    from loopgnn_ros.data.synth.generator import default_aliasing
    from loopgnn_ros.learn.dataset import synthetic_keyframes

    level = default_aliasing(dataset, split) if aliasing is None else aliasing
    spacing = "" if keyframe_distance_m is None else f"-{keyframe_distance_m:g}m"
    name = f"synth-{dataset}-{split}-{seed}-{n_frames}{spacing}" + ("" if level == "none" else f"-{level}")
    path = None if cache_dir is None else Path(cache_dir) / f"{name}-images{INPUT_SIZE[0]}.npz"

    def build() -> Iterable[ImageSet]:
        _, frames = synthetic_keyframes(dataset, seed, split, n_frames, keyframe_distance_m, aliasing=level)
        yield ImageSet.from_frames(name, ((image, pose) for _, image, pose in frames))

    return _cached(path, build())


def sequence_image_set(
    path: Path, spec: SourceSpec | None = None, *, cache_dir: Path | None = None
) -> ImageSet:
    """Return the keyframes of a bag, keyframe folder or image folder (``load_sequence`` input)."""
    from loopgnn_ros.data.sources import load_sequence

    path = Path(path)
    name = path.stem if path.is_file() else path.name
    cached = None if cache_dir is None else Path(cache_dir) / f"{name}-images{INPUT_SIZE[0]}.npz"

    def build() -> Iterable[ImageSet]:
        seq = load_sequence(path, spec, cache_dir=cache_dir)
        gt = seq.gt_poses
        yield ImageSet.from_frames(
            seq.name, ((seq.image(i), None if gt is None else gt[i]) for i in range(len(seq)))
        )

    return _cached(cached, build())
