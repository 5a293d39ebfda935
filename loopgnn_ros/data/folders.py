"""Keyframe folders (the released LoopGNN layout) and image folders with a loop ground-truth matrix.

Keyframe folder: one keyframe per prefix, in sorted order, e.g. for TD2::

    000000_image_left_color.png   raw camera image (NCLT: 000000_cam5.png)
    000000_gt_pose.npy            4x4 ground truth relative to the first keyframe
    000000_gt_abs_pose.npy        4x4 ground truth in the world frame (optional; preferred for labels)
    000000_ov_msckf_pose.npy      4x4 odometry pose (optional; else the ground truth is the pose)

What is known of the released data (the reference implementation, robot-learning-freiburg/loopgnn,
``learning/loopgnn/data/{td2,nclt}_keyframes.py``, ``data/nclt/keyframe_saver.py``, ``README.md``):
one zip per sequence (``aisdatasets.cs.uni-freiburg.de/loopgnn/<td2|nclt>/<train|test>/<sequence>.zip``),
a folder per sequence. NCLT files are ``{index:06d}_cam5.png`` (undistorted, turned upright: 1232 x 1616),
``_gt_abs_pose.npy`` (float64 4x4 of NCLT's ground truth as it is, NED world and FRD body) and
``_gt_pose.npy`` (``inv(T_0) @ T_i``), a keyframe every 0.5 m of ground-truth path; their poses are turned
to the FLU frames of `loopgnn_ros.data.nclt_raw` on reading (dataset ``nclt``). TD2 files are
``*_image_left_color.png`` (1024 x 544), ``_gt_pose.npy``, ``_gt_abs_pose.npy`` and
``_ov_msckf_pose.npy`` (OpenVINS' estimate); their prefix and pose frames are not documented there.
There are no split files: the splits are the sequence lists of ``learning/config/config_<dataset>.yaml``
and the download paths.

The prefix is a keyframe index or a stamp (integer nanoseconds when it has 16 digits or more,
seconds when it has a decimal point or 10 digits). Image folder: images in natural sort order
(``img2.png`` before ``img10.png``), no poses, and optionally a loop matrix whose entry
``[i, j]`` is non-zero when frame i revisits frame j (``.npy``, ``.txt``/``.csv``, ``.mat`` or an image),
as New College and City Centre are distributed.

Sizes: a keyframe folder is prepared like a bag of its dataset (``prepare`` in its config: 512 x 512, the
paper's). An image folder keeps its aspect ratio by default: its long side is scaled to 512 px
(`loopgnn_ros.data.preparation`; ``native`` or an exact ``WxH`` on request; with a dataset config, the
dataset's size unless one is given), and its intrinsics are those of the prepared image. An image folder
whose frames share a dark circular lens border (a fisheye-like lens) has it filled from each frame's
content before resizing (`loopgnn_ros.data.lens_rim`; ``rim_mask="off"`` keeps it).
"""

from __future__ import annotations

import itertools
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import BODY_T_OPTICAL
from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.data.datasets import DatasetConfig, load_dataset_config
from loopgnn_ros.data.lens_rim import MAX_SAMPLES, LensCircle, detect_lens_circle, fill_outside
from loopgnn_ros.data.preparation import DEFAULT_IMAGE_SIZE, RIM_MASKS, ImageSize
from loopgnn_ros.data.sequence import KeyframeSequence

__all__ = [
    "IMAGE_SUFFIXES",
    "KEYFRAME_IMAGE_SUFFIXES",
    "FolderError",
    "is_keyframe_folder",
    "list_images",
    "load_image_folder",
    "load_keyframe_folder",
    "natural_key",
    "parse_stamp",
    "read_loop_matrix",
    "read_rgb",
    "write_keyframe_folder",
    "write_rgb",
]

_LOG = logging.getLogger(__name__)

#: image file name suffix of each dataset in the released keyframe folders
KEYFRAME_IMAGE_SUFFIXES: dict[str, str] = {
    "td2": "_image_left_color.png",
    "nclt": "_cam5.png",
}
#: the dataset a folder's image names tell (the released NCLT keyframes are real NCLT frames)
_DETECTED = {"_image_left_color.png": "td2", "_cam5.png": "nclt"}
#: datasets whose released poses are NCLT's NED / FRD frames, turned to FLU on reading
_NED_POSES = ("nclt",)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff")
_GT = "_gt_pose.npy"
_GT_ABS = "_gt_abs_pose.npy"
_ODOM = "_ov_msckf_pose.npy"
#: nominal spacing of keyframes whose prefix is an index, not a stamp
_INDEX_PERIOD_NS = 1_000_000_000
#: horizontal field of view assumed for image folders without a dataset config
_DEFAULT_HFOV_DEG = 60.0


class FolderError(ValueError):
    """A folder does not have the expected layout."""


def natural_key(name: str) -> tuple[tuple[int, int | str], ...]:
    """Return a sort key that orders embedded numbers numerically (``a2`` before ``a10``)."""
    parts = re.split(r"(\d+)", name)
    return tuple((0, int(p)) if p.isdigit() else (1, p.lower()) for p in parts if p)


def parse_stamp(prefix: str, index: int) -> int:
    """Return the stamp in nanoseconds of a keyframe file prefix (see the module docstring)."""
    text = prefix.strip()
    if re.fullmatch(r"\d+\.\d*", text):
        seconds, _, frac = text.partition(".")
        return int(seconds) * 1_000_000_000 + int((frac + "000000000")[:9])
    if re.fullmatch(r"\d+", text):
        if len(text) >= 16:
            return int(text)
        if len(text) in (10, 11):
            return int(text) * 1_000_000_000
        return index * _INDEX_PERIOD_NS
    raise FolderError(f"cannot read a keyframe index or stamp from file prefix {prefix!r}")


def read_rgb(path: Path) -> npt.NDArray[np.uint8]:
    """Read an image file as uint8 RGB (16-bit files are scaled to 8 bit)."""
    read = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if read is None:
        raise FolderError(f"cannot read image {path}: missing or not an image")
    image = np.asarray(read)
    if image.dtype == np.uint16:
        image = (image // 257).astype(np.uint8)
    if image.ndim == 2:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2RGB), dtype=np.uint8)
    code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return np.asarray(cv2.cvtColor(image, code), dtype=np.uint8)


def write_rgb(path: Path, image: npt.NDArray[np.uint8]) -> None:
    """Write a uint8 RGB (or mono) image file; the format follows the suffix."""
    arr = np.asarray(image)
    data = arr if arr.ndim == 2 else cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), data):
        raise OSError(f"cannot write image {path}")


def _load_pose(path: Path) -> npt.NDArray[np.float64]:
    pose = np.load(path, allow_pickle=False)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise FolderError(f"{path}: expected a finite 4x4 pose, got shape {pose.shape}")
    return np.asarray(pose, dtype=np.float64)


def _scaled_valid_rows(config: DatasetConfig, image_height: int) -> int | None:
    if config.valid_rows >= config.height:
        return None
    return round(config.valid_rows * image_height / config.height)


@dataclass(frozen=True)
class _PreparedFiles:
    """Lazy image source: read a file, fill its lens rim (if found) and prepare it for the extractor."""

    paths: tuple[Path, ...]
    width: int
    height: int
    config: DatasetConfig | None
    rim: LensCircle | None = None

    def __call__(self, index: int) -> npt.NDArray[np.uint8]:
        raw = read_rgb(self.paths[index])
        if self.rim is not None:
            raw = fill_outside(raw, self.rim)
        valid = None if self.config is None else _scaled_valid_rows(self.config, raw.shape[0])
        return prepare_image(raw, self.width, self.height, valid)


def is_keyframe_folder(path: Path) -> bool:
    """Return True if ``path`` is a folder in the released keyframe layout."""
    return path.is_dir() and any(path.glob(f"*{_GT}"))


def detect_keyframe_dataset(path: Path) -> str:
    """Return the dataset name a keyframe folder's image names tell.

    Raises:
        FolderError: if they tell none or several.
    """
    found = [name for suffix, name in _DETECTED.items() if any(path.glob(f"*{suffix}"))]
    if len(found) != 1:
        raise FolderError(
            f"{path}: cannot tell the dataset from the image names (found {found or 'none'} of "
            f"{list(_DETECTED)}); pass dataset='td2' or 'nclt'"
        )
    return found[0]


def load_keyframe_folder(path: Path, *, dataset: str | None = None) -> KeyframeSequence:
    """Load a keyframe folder in the released LoopGNN layout (images are prepared lazily).

    Raises:
        FolderError: if files are missing or unpaired.
    """
    path = Path(path)
    name = dataset or detect_keyframe_dataset(path)
    config = load_dataset_config(name)
    suffix = KEYFRAME_IMAGE_SUFFIXES.get(config.name, KEYFRAME_IMAGE_SUFFIXES["td2"])
    images = sorted(path.glob(f"*{suffix}"), key=lambda p: natural_key(p.name))
    if not images:
        raise FolderError(f"{path}: no '*{suffix}' images of dataset {config.name!r}")
    prefixes = [p.name[: -len(suffix)] for p in images]
    missing = [pre for pre in prefixes if not (path / f"{pre}{_GT}").is_file()]
    if missing:
        raise FolderError(f"{path}: {len(missing)} images have no {_GT} (first: {missing[0]}{_GT})")
    has_abs = all((path / f"{pre}{_GT_ABS}").is_file() for pre in prefixes)
    has_odom = all((path / f"{pre}{_ODOM}").is_file() for pre in prefixes)
    gt_rel = np.stack([_load_pose(path / f"{pre}{_GT}") for pre in prefixes])
    gt = np.stack([_load_pose(path / f"{pre}{_GT_ABS}") for pre in prefixes]) if has_abs else gt_rel
    odom = np.stack([_load_pose(path / f"{pre}{_ODOM}") for pre in prefixes]) if has_odom else gt_rel
    if config.name in _NED_POSES:
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        gt_rel, gt, odom = (flip @ p @ flip for p in (gt_rel, gt, odom))
    stamps = [parse_stamp(pre, i) for i, pre in enumerate(prefixes)]
    if any(b <= a for a, b in itertools.pairwise(stamps)):
        raise FolderError(f"{path}: keyframe stamps do not increase in sorted file order")
    keyframes = [Keyframe(id=i, stamp_ns=s, pose=odom[i]) for i, s in enumerate(stamps)]
    _LOG.info(
        "keyframe folder %s: %d keyframes (%s), poses from %s",
        path,
        len(keyframes),
        config.name,
        "odometry" if has_odom else "ground truth",
    )
    return KeyframeSequence(
        name=path.name,
        intrinsics=config.prepared_intrinsics,
        body_t_camera=config.body_t_camera.copy(),
        keyframes=keyframes,
        gt_poses=gt,
        loop_gt=None,
        image_source=_PreparedFiles(tuple(images), config.prepare_width, config.prepare_height, config),
        dataset=config.name,
        source=str(path),
    )


def write_keyframe_folder(
    path: Path,
    dataset: str,
    *,
    stamps_ns: Sequence[int],
    images: Sequence[npt.NDArray[np.uint8]] | Callable[[int], npt.NDArray[np.uint8]],
    gt_poses: npt.ArrayLike,
    odom_poses: npt.ArrayLike | None = None,
) -> Path:
    """Write keyframes in the released layout, prefixed by their stamp (ns, 19 digits); return the folder.

    ``gt_pose.npy`` is relative to the first keyframe as released, ``gt_abs_pose.npy`` absolute,
    ``ov_msckf_pose.npy`` the odometry when given; NCLT poses (FLU) are written in NCLT's NED / FRD frames
    as released. The release itself prefixes NCLT keyframes by a 6-digit index, not a stamp. Images are RGB
    at any size (raw size as released).
    """
    suffix = KEYFRAME_IMAGE_SUFFIXES.get(dataset)
    if suffix is None:
        raise FolderError(f"no keyframe-folder image name for dataset {dataset!r}: use td2 or nclt")
    gt = np.asarray(gt_poses, dtype=np.float64)
    if gt.shape != (len(stamps_ns), 4, 4):
        raise FolderError(f"need one 4x4 ground-truth pose per stamp, got shape {gt.shape}")
    odom = None if odom_poses is None else np.asarray(odom_poses, dtype=np.float64)
    if dataset in _NED_POSES:  # released NCLT poses are NED / FRD: the flip is its own inverse
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        gt = flip @ gt @ flip
        odom = None if odom is None else flip @ odom @ flip
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    first_inv = np.linalg.inv(gt[0]) if len(gt) else np.eye(4)
    for i, stamp in enumerate(stamps_ns):
        prefix = f"{int(stamp):019d}"
        image = images(i) if callable(images) else images[i]
        write_rgb(path / f"{prefix}{suffix}", image)
        np.save(path / f"{prefix}{_GT}", first_inv @ gt[i], allow_pickle=False)
        np.save(path / f"{prefix}{_GT_ABS}", gt[i], allow_pickle=False)
        if odom is not None:
            np.save(path / f"{prefix}{_ODOM}", odom[i], allow_pickle=False)
    return path


def list_images(path: Path) -> list[Path]:
    """Return the image files of a folder in natural sort order."""
    files = [p for p in Path(path).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(p.name))


def read_loop_matrix(path: Path, n_frames: int | None = None) -> npt.NDArray[np.bool_]:
    """Read a loop ground-truth matrix (non-zero = loop) and return it as symmetric bool, diagonal False.

    Raises:
        FolderError: if the file cannot be read or is not ``n_frames x n_frames``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise FolderError(f"loop ground truth {path} does not exist")
    matrix: np.ndarray
    if suffix == ".npy":
        matrix = np.load(path, allow_pickle=False)
    elif suffix in (".txt", ".csv"):
        text = path.read_text(encoding="utf-8")
        matrix = np.loadtxt(path, delimiter="," if "," in text else None, ndmin=2)
    elif suffix == ".mat":
        from scipy.io import loadmat

        arrays = [v for k, v in loadmat(path).items() if not k.startswith("__") and np.ndim(v) == 2]
        if len(arrays) != 1:
            raise FolderError(f"{path}: expected one 2-D matrix in the .mat file, found {len(arrays)}")
        matrix = np.asarray(arrays[0])
    elif suffix in IMAGE_SUFFIXES:
        read = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if read is None:
            raise FolderError(f"cannot read loop matrix image {path}")
        matrix = read
    else:
        raise FolderError(f"{path}: loop matrix must be .npy, .txt, .csv, .mat or an image")
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise FolderError(f"{path}: loop matrix must be square, got shape {matrix.shape}")
    if n_frames is not None and matrix.shape[0] != n_frames:
        raise FolderError(f"{path}: loop matrix is {matrix.shape[0]}x{matrix.shape[0]} for {n_frames} images")
    loops = np.asarray(matrix != 0, dtype=bool)
    loops = loops | loops.T
    np.fill_diagonal(loops, False)
    return loops


def _folder_camera(
    first: Path, config: DatasetConfig | None, size: ImageSize | None
) -> tuple[CameraIntrinsics, int, int]:
    """Return the intrinsics of the prepared images and their size (see the module docstring)."""
    if config is not None:
        if size is None:
            return config.prepared_intrinsics, *config.prepared_size
        width, height = size.resolve(config.width, config.height)
        return config.intrinsics.scaled(width, height), width, height
    h, w = read_rgb(first).shape[:2]
    width, height = (size or DEFAULT_IMAGE_SIZE).resolve(w, h)
    focal = (w / 2.0) / np.tan(np.radians(_DEFAULT_HFOV_DEG) / 2.0)
    _LOG.warning(
        "image folder has no calibration: assuming a %.0f deg horizontal field of view (pass a dataset)",
        _DEFAULT_HFOV_DEG,
    )
    return CameraIntrinsics(focal, focal, w / 2.0, h / 2.0, w, h).scaled(width, height), width, height


def _find_rim(path: Path, images: Sequence[Path]) -> LensCircle | None:
    """Return the dark lens border a sample of the folder's frames share, or None."""
    picks = np.unique(np.linspace(0, len(images) - 1, min(MAX_SAMPLES, len(images))).round().astype(int))
    circle = detect_lens_circle([read_rgb(images[i]) for i in picks])
    if circle is not None:
        _LOG.info(
            "image folder %s: dark lens border found (circle at (%.1f, %.1f), radius %.1f px): filling "
            "outside radius %.1f px from each frame (%.0f %% of the pixels kept; rim_mask='off' keeps it)",
            path,
            circle.cx,
            circle.cy,
            circle.radius,
            circle.keep_radius,
            100 * circle.kept_fraction(),
        )
    return circle


def load_image_folder(
    path: Path,
    *,
    loop_gt: Path | None = None,
    dataset: str | None = None,
    image_size: ImageSize | None = None,
    rim_mask: str = "auto",
) -> KeyframeSequence:
    """Load an image folder: every image is a keyframe (identity poses, 1 s apart), optional loop matrix.

    Args:
        path: the folder (images in natural sort order).
        loop_gt: loop matrix of the images.
        dataset: dataset config of the camera (its intrinsics; its size unless ``image_size`` is given).
        image_size: size the images are prepared at; None = long side 512 px, aspect kept (with a dataset:
            the dataset's size).
        rim_mask: ``auto`` fills a dark circular lens border if the frames share one; ``off`` never does.

    Raises:
        FolderError: if there are no images or the loop matrix does not fit.
        ValueError: if ``rim_mask`` is not one of `RIM_MASKS`.
    """
    if rim_mask not in RIM_MASKS:
        raise ValueError(f"rim_mask must be one of {RIM_MASKS}, not {rim_mask!r}")
    path = Path(path)
    images = list_images(path)
    if not images:
        raise FolderError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)})")
    config = load_dataset_config(dataset) if dataset else None
    intrinsics, width, height = _folder_camera(images[0], config, image_size)
    rim = _find_rim(path, images) if rim_mask == "auto" else None
    loops = None if loop_gt is None else read_loop_matrix(loop_gt, len(images))
    keyframes = [Keyframe(id=i, stamp_ns=i * _INDEX_PERIOD_NS) for i in range(len(images))]
    _LOG.info(
        "image folder %s: %d images prepared at %d x %d, loop matrix: %s",
        path,
        len(images),
        width,
        height,
        loop_gt or "none",
    )
    return KeyframeSequence(
        name=path.name,
        intrinsics=intrinsics,
        body_t_camera=(config.body_t_camera.copy() if config is not None else BODY_T_OPTICAL.copy()),
        keyframes=keyframes,
        gt_poses=None,
        loop_gt=loops,
        image_source=_PreparedFiles(tuple(images), width, height, config, rim),
        dataset=None if config is None else config.name,
        source=str(path),
    )
