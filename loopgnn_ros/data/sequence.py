"""The sequence types every reader produces: `KeyframeSequence` and the streamed `KeyframeRecord`.

The readers (`loopgnn_ros.data.bags`, `loopgnn_ros.data.folders`) and the keyframe cache
(`loopgnn_ros.data.cache`) build these; `loopgnn_ros.data.sources.load_sequence` picks the reader.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.data.labels import loop_label_matrix

__all__ = ["ImageSource", "KeyframeRecord", "KeyframeSequence"]

#: image loader of a sequence: keyframe index -> prepared uint8 RGB image
ImageSource = Callable[[int], npt.NDArray[np.uint8]]


@dataclass(frozen=True)
class _InMemory:
    images: tuple[npt.NDArray[np.uint8], ...]

    def __call__(self, index: int) -> npt.NDArray[np.uint8]:
        return self.images[index]


@dataclass
class KeyframeSequence:
    """Keyframes of one recording with their prepared images.

    Attributes:
        name: sequence name (file or folder name).
        intrinsics: intrinsics of the prepared images.
        body_t_camera: 4x4 pose of the camera optical frame in the body frame.
        keyframes: ids ``0..N-1`` in time order; pose = odometry (or ground truth without odometry).
        gt_poses: ``[N x 4 x 4]`` ground-truth ``T_world_body``, None when unknown (image folders).
        loop_gt: ``[N x N]`` bool given loop matrix (image folders), else None.
        image_source: loader of prepared images by keyframe index.
        dataset: dataset config name, if known.
        source: path the sequence was read from.
        cache_path: cache entry folder holding this sequence, if cached (others may add files there).
    """

    name: str
    intrinsics: CameraIntrinsics
    body_t_camera: npt.NDArray[np.float64]
    keyframes: list[Keyframe]
    gt_poses: npt.NDArray[np.float64] | None
    loop_gt: npt.NDArray[np.bool_] | None
    image_source: ImageSource | None = field(default=None, repr=False, compare=False)
    dataset: str | None = None
    source: str = ""
    cache_path: Path | None = None

    def __post_init__(self) -> None:
        n = len(self.keyframes)
        if [k.id for k in self.keyframes] != list(range(n)):
            raise ValueError("keyframe ids must be 0..N-1 in order")
        if self.gt_poses is not None and np.shape(self.gt_poses) != (n, 4, 4):
            raise ValueError(f"gt_poses must be [{n} x 4 x 4], got {np.shape(self.gt_poses)}")
        if self.loop_gt is not None and np.shape(self.loop_gt) != (n, n):
            raise ValueError(f"loop_gt must be [{n} x {n}], got {np.shape(self.loop_gt)}")

    @classmethod
    def from_images(
        cls,
        *,
        name: str,
        intrinsics: CameraIntrinsics,
        body_t_camera: npt.NDArray[np.float64],
        keyframes: list[Keyframe],
        images: list[npt.NDArray[np.uint8]],
        gt_poses: npt.NDArray[np.float64] | None = None,
        loop_gt: npt.NDArray[np.bool_] | None = None,
        dataset: str | None = None,
        source: str = "",
    ) -> KeyframeSequence:
        """Build a sequence holding its prepared images in memory."""
        if len(images) != len(keyframes):
            raise ValueError(f"{len(images)} images for {len(keyframes)} keyframes")
        return cls(
            name=name,
            intrinsics=intrinsics,
            body_t_camera=body_t_camera,
            keyframes=keyframes,
            gt_poses=gt_poses,
            loop_gt=loop_gt,
            image_source=_InMemory(tuple(images)),
            dataset=dataset,
            source=source,
        )

    def __len__(self) -> int:
        """Return the number of keyframes."""
        return len(self.keyframes)

    def image(self, i: int) -> npt.NDArray[np.uint8]:
        """Return the prepared uint8 RGB image of keyframe ``i``."""
        if self.image_source is None:
            raise ValueError(f"sequence {self.name!r} has no images attached")
        if not 0 <= i < len(self.keyframes):
            raise IndexError(f"keyframe {i} out of range 0..{len(self.keyframes) - 1}")
        return self.image_source(i)

    @property
    def stamps_ns(self) -> npt.NDArray[np.int64]:
        """Return the ``[N]`` keyframe stamps."""
        return np.asarray([k.stamp_ns for k in self.keyframes], dtype=np.int64)

    @property
    def poses(self) -> npt.NDArray[np.float64]:
        """Return the ``[N x 4 x 4]`` keyframe (odometry) poses."""
        if not self.keyframes:
            return np.zeros((0, 4, 4), dtype=np.float64)
        return np.stack([k.pose for k in self.keyframes]).astype(np.float64)

    def labels(
        self, *, max_translation_m: float = 4.0, max_rotation_deg: float = 30.0
    ) -> npt.NDArray[np.bool_]:
        """Return the ``[N x N]`` ground-truth loops: the given matrix, else from the ground-truth poses.

        Raises:
            ValueError: if the sequence has neither.
        """
        if self.loop_gt is not None:
            return self.loop_gt
        if self.gt_poses is None:
            raise ValueError(f"sequence {self.name!r} has no ground truth (no poses, no loop matrix)")
        return loop_label_matrix(
            self.gt_poses, max_translation_m=max_translation_m, max_rotation_deg=max_rotation_deg
        )


@dataclass(frozen=True)
class KeyframeRecord:
    """One extracted keyframe on its way into a sequence or a cache entry."""

    keyframe: Keyframe
    image: npt.NDArray[np.uint8]
    gt_pose: npt.NDArray[np.float64] | None = None
