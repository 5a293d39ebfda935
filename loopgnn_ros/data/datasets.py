"""Dataset configurations (``config/datasets/*.yaml``): topics, camera, extrinsics, preparation.

The same file drives the bag readers and the synthetic generator's preset of that name, so a
synthetic ``td2`` bag looks like a TartanDrive 2.0 bag to every part of the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.image import prepared_size
from loopgnn_ros.core.types import CameraIntrinsics

__all__ = [
    "DATASET_ALIASES",
    "DATASET_NAMES",
    "INTRINSICS_SOURCES",
    "KEYFRAME_POSES",
    "SYNTH_PRESETS",
    "DatasetConfig",
    "DatasetTopics",
    "FrameIds",
    "config_dir",
    "load_dataset_config",
]

#: the shipped dataset configs (``config/datasets/<name>.yaml``), in the order topic detection tries them
DATASET_NAMES = ("td2", "nclt")
#: other names of the shipped configs (``--dataset nclt-ros1``: the nclt2ros bags the nclt config reads)
DATASET_ALIASES = {"nclt": "nclt"}
#: the datasets the synthetic generator imitates
SYNTH_PRESETS = ("td2", "nclt")
#: where the nodes take the intrinsics from: the bag's camera_info topic, or the config (bags without one)
INTRINSICS_SOURCES = ("camera_info", "config")
#: which pose stream the keyframe spacing is measured on
KEYFRAME_POSES = ("odometry", "ground_truth")


def config_dir() -> Path:
    """Return the folder holding ``detector.yaml``, ``pose_graph.yaml`` and ``datasets/``.

    Looks in the source checkout first, then in the ament share folder of an installed package.
    """
    here = Path(__file__).resolve().parents[2] / "config"
    if (here / "datasets").is_dir():
        return here
    try:
        from importlib import import_module

        share = import_module("ament_index_python.packages").get_package_share_directory
        return Path(share("loopgnn_ros")) / "config"
    except Exception as exc:  # pragma: no cover - only without a checkout and without ament
        raise FileNotFoundError(f"cannot find the loopgnn_ros config folder (looked in {here})") from exc


@dataclass(frozen=True)
class DatasetTopics:
    """Topic names of one dataset's bags."""

    image: str
    camera_info: str
    odometry: str
    ground_truth: str


@dataclass(frozen=True)
class FrameIds:
    """Frame ids of one dataset's bags (the synthetic preset writes them)."""

    camera: str = ""
    odometry: str = "odom"
    ground_truth: str = "world"
    body: str = "base_link"


@dataclass(frozen=True)
class DatasetConfig:
    """One dataset's layout.

    Attributes:
        name: short name (``td2``, ``nclt`` or a user's own).
        bag_format: ``ros1`` or ``ros2``: the format the synthetic preset writes.
        topics: topic names.
        width, height: raw image size on the bag.
        encoding: raw image encoding on the bag.
        valid_rows: rows at or below this index are blanked (a vehicle hood); ``height`` = none.
        intrinsics: pinhole intrinsics at ``width x height``.
        body_t_camera: 4x4 pose of the camera optical frame in the body frame.
        prepare_width, prepare_height: size the images are resized to before extraction; a 0 takes that
            side from the aspect ratio (`loopgnn_ros.core.image.prepared_size`).
        frame_rate_hz: camera rate the synthetic preset writes.
        keyframe_distance_m: path length between keyframes.
        pairing_tolerance_ns: image / odometry stamps closer than this are paired.
        retrieval_ratio: default VLAD neighbourhood as a fraction of the map.
        intrinsics_source: ``camera_info`` (the bags carry it) or ``config`` (they do not: the nodes'
            parameter file holds the intrinsics above).
        keyframe_poses: ``odometry`` or ``ground_truth``: the path keyframes are spaced on (the keyframe pose
            itself stays the odometry where there is one).
        frame_ids: frame ids of the camera (empty: ``<name>_camera_optical``), odometry, ground truth, body.
        synthetic_scale: the synthetic preset renders at this fraction of ``width x height``.
    """

    name: str
    bag_format: str
    topics: DatasetTopics
    width: int
    height: int
    encoding: str
    valid_rows: int
    intrinsics: CameraIntrinsics
    body_t_camera: npt.NDArray[np.float64]
    prepare_width: int
    prepare_height: int
    frame_rate_hz: float
    keyframe_distance_m: float
    pairing_tolerance_ns: int
    retrieval_ratio: float
    intrinsics_source: str = "camera_info"
    keyframe_poses: str = "odometry"
    frame_ids: FrameIds = FrameIds()
    synthetic_scale: float = 1.0

    @property
    def camera_frame(self) -> str:
        """Return the frame id of the camera images."""
        return self.frame_ids.camera or f"{self.name}_camera_optical"

    def synthetic(self) -> DatasetConfig:
        """Return the config the synthetic preset renders with (size, intrinsics at ``synthetic_scale``)."""
        if self.synthetic_scale == 1.0:
            return self
        width, height = round(self.width * self.synthetic_scale), round(self.height * self.synthetic_scale)
        rows = height if self.valid_rows >= self.height else round(self.valid_rows * self.synthetic_scale)
        intr = self.intrinsics.scaled(width, height)
        return replace(
            self, width=width, height=height, valid_rows=rows, intrinsics=intr, synthetic_scale=1.0
        )

    @property
    def prepared_size(self) -> tuple[int, int]:
        """Return the ``(width, height)`` of the prepared images (a 0 prepare side resolved)."""
        return prepared_size(self.width, self.height, self.prepare_width, self.prepare_height)

    @property
    def prepared_intrinsics(self) -> CameraIntrinsics:
        """Return the intrinsics of images after resizing to the prepare size."""
        return self.intrinsics.scaled(*self.prepared_size)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DatasetConfig:
        """Build a config from the parsed YAML mapping.

        Raises:
            ValueError: if a key is missing or a value is out of range.
        """
        try:
            topics = DatasetTopics(**{k: str(v) for k, v in data["topics"].items()})
            image = data["image"]
            intr = data["intrinsics"]
            width, height = int(image["width"]), int(image["height"])
            ext = data["body_t_camera"]
            body_t_camera = np.eye(4)
            body_t_camera[:3, :3] = Rotation.from_euler(
                "xyz", ext["rotation_rpy_deg"], degrees=True
            ).as_matrix()
            body_t_camera[:3, 3] = np.asarray(ext["translation"], dtype=np.float64)
            config = cls(
                name=str(data["name"]),
                bag_format=str(data["bag_format"]),
                topics=topics,
                width=width,
                height=height,
                encoding=str(image["encoding"]),
                valid_rows=int(image.get("valid_rows", height)),
                intrinsics=CameraIntrinsics(
                    float(intr["fx"]),
                    float(intr["fy"]),
                    float(intr["cx"]),
                    float(intr["cy"]),
                    width,
                    height,
                ),
                body_t_camera=body_t_camera,
                prepare_width=int(data["prepare"]["width"]),
                prepare_height=int(data["prepare"]["height"]),
                frame_rate_hz=float(data["frame_rate_hz"]),
                keyframe_distance_m=float(data["keyframe_distance_m"]),
                pairing_tolerance_ns=int(float(data["pairing_tolerance_s"]) * 1e9),
                retrieval_ratio=float(data["retrieval_ratio"]),
                intrinsics_source=str(data.get("intrinsics_source", "camera_info")),
                keyframe_poses=str(data.get("keyframe_poses", "odometry")),
                frame_ids=FrameIds(**{k: str(v) for k, v in (data.get("frame_ids") or {}).items()}),
                synthetic_scale=float(data.get("synthetic_scale", 1.0)),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"dataset config is missing or has a malformed entry: {exc}") from exc
        if config.bag_format not in ("ros1", "ros2"):
            raise ValueError(f"bag_format must be ros1 or ros2, not {config.bag_format!r}")
        if config.intrinsics_source not in INTRINSICS_SOURCES:
            raise ValueError(
                f"intrinsics_source must be one of {INTRINSICS_SOURCES}, not {config.intrinsics_source!r}"
            )
        if config.keyframe_poses not in KEYFRAME_POSES:
            raise ValueError(f"keyframe_poses must be one of {KEYFRAME_POSES}, not {config.keyframe_poses!r}")
        if not 0 < config.synthetic_scale <= 1:
            raise ValueError(f"synthetic_scale must be in (0, 1], got {config.synthetic_scale}")
        if not 0 < config.valid_rows <= config.height:
            raise ValueError(f"valid_rows must be in (0, {config.height}], got {config.valid_rows}")
        config.prepared_size  # noqa: B018 - raises ValueError for an impossible prepare size
        if config.keyframe_distance_m <= 0 or not 0 < config.retrieval_ratio <= 1:
            raise ValueError("keyframe_distance_m must be > 0 and retrieval_ratio in (0, 1]")
        return config


def load_dataset_config(name_or_path: str | Path) -> DatasetConfig:
    """Load a dataset config by name (``td2``, ``nclt``; alias ``nclt``) or from a YAML file path.

    Raises:
        FileNotFoundError: if no such dataset config exists.
        ValueError: if the file is not a valid dataset config.
    """
    path = Path(DATASET_ALIASES.get(str(name_or_path), str(name_or_path)))
    if not path.suffix:
        path = config_dir() / "datasets" / f"{path}.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"no dataset config {name_or_path!r}: expected one of {DATASET_NAMES} or a YAML path"
        )
    with path.open(encoding="utf-8") as stream:
        data = yaml.safe_load(stream)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a YAML mapping")
    return DatasetConfig.from_dict(data)
