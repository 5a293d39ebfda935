"""A sequence of keyframes with prepared images, poses and ground truth, and `load_sequence` to read one.

`load_sequence` accepts a ROS 1 ``.bag``, a ROS 2 bag folder or its ``.mcap``/``.db3`` file, a keyframe
folder in the released LoopGNN layout, or an image folder with a loop matrix. With ``cache_dir`` the
prepared keyframes are stored once (`loopgnn_ros.data.cache`) and read back on later calls.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.data.labels import loop_label_matrix

__all__ = ["BAG_SUFFIXES", "ImageSource", "KeyframeSequence", "is_bag", "load_sequence", "read_source"]

#: image loader of a sequence: keyframe index -> prepared uint8 RGB image
ImageSource = Callable[[int], npt.NDArray[np.uint8]]
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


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


def is_bag(path: Path) -> bool:
    """Return True if ``path`` looks like a ROS 1 or ROS 2 bag."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in BAG_SUFFIXES


def load_sequence(
    path: Path,
    *,
    dataset: str | None = None,
    loop_gt: Path | None = None,
    keyframe_distance_m: float | None = None,
    cache_dir: Path | None = None,
    progress: bool = False,
) -> KeyframeSequence:
    """Load the keyframes of a bag, a keyframe folder or an image folder.

    Args:
        path: ROS 1 ``.bag``, ROS 2 bag folder / ``.mcap`` / ``.db3``, keyframe folder or image folder.
        dataset: dataset config name or YAML path; detected from the topics or file names if None.
        loop_gt: loop ground-truth matrix of an image folder.
        keyframe_distance_m: keyframe spacing for bags (default: the dataset config's).
        cache_dir: store prepared keyframes here and reuse them while the source is unchanged.
        progress: show a progress bar while reading a bag.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the source cannot be read (missing topics, bad folder layout, ...).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path} does not exist: expected a bag, a keyframe folder or an image folder"
        )
    if cache_dir is not None:
        from loopgnn_ros.data.cache import KeyframeCache

        return KeyframeCache(cache_dir).load_or_extract(
            path,
            dataset=dataset,
            loop_gt=loop_gt,
            keyframe_distance_m=keyframe_distance_m,
            progress=progress,
        )
    return read_source(
        path, dataset=dataset, loop_gt=loop_gt, keyframe_distance_m=keyframe_distance_m, progress=progress
    )


def read_source(
    path: Path,
    *,
    dataset: str | None = None,
    loop_gt: Path | None = None,
    keyframe_distance_m: float | None = None,
    progress: bool = False,
) -> KeyframeSequence:
    """Read a source without any cache (see `load_sequence`); bag images are held in memory."""
    from loopgnn_ros.data import folders

    path = Path(path)
    if is_bag(path):
        from loopgnn_ros.data.bags import load_bag_sequence

        return load_bag_sequence(
            path, dataset=dataset, keyframe_distance_m=keyframe_distance_m, progress=progress
        )
    if not path.is_dir():
        raise ValueError(
            f"{path}: not a bag ({', '.join(BAG_SUFFIXES)} or a folder with metadata.yaml) or a folder"
        )
    if folders.is_keyframe_folder(path):
        return folders.load_keyframe_folder(path, dataset=dataset)
    return folders.load_image_folder(path, loop_gt=loop_gt, dataset=dataset)
