"""Settings of the ``detector`` node around the detector (its parameters besides :class:`DetectorConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.sessions import SessionConfig
from loopgnn_ros.core.settings import Setting, setting, validate
from loopgnn_ros.core.store import DESCRIPTOR_DTYPES
from loopgnn_ros.nodes.params import parameter_settings

__all__ = ["IMAGE_TRANSPORTS", "DetectorNodeConfig", "Extrinsic", "detector_settings"]

#: how the node subscribes to the image: ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``
IMAGE_TRANSPORTS = ("raw", "compressed")

_MAX = 1e9  # "no limit" of lengths and coordinates, as a finite bound ROS parameter ranges can show


@dataclass(frozen=True)
class Extrinsic:
    """Camera optical frame in the body frame (``T_body_camera``): translation and roll/pitch/yaw."""

    x: float = setting(0.0, "camera position x in the body frame (m)", low=-_MAX, high=_MAX)
    y: float = setting(0.0, "camera position y in the body frame (m)", low=-_MAX, high=_MAX)
    z: float = setting(0.0, "camera position z in the body frame (m)", low=-_MAX, high=_MAX)
    roll_deg: float = setting(
        -90.0, "camera optical frame roll in the body frame (deg)", low=-360.0, high=360.0
    )
    pitch_deg: float = setting(
        0.0, "camera optical frame pitch in the body frame (deg)", low=-360.0, high=360.0
    )
    yaw_deg: float = setting(
        -90.0, "camera optical frame yaw in the body frame (deg)", low=-360.0, high=360.0
    )

    def __post_init__(self) -> None:
        validate(self)

    def matrix(self) -> npt.NDArray[np.float64]:
        """Return the 4x4 ``T_body_camera`` (extrinsic x-y-z Euler angles, as the dataset configs)."""
        from scipy.spatial.transform import Rotation

        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler(
            "xyz", [self.roll_deg, self.pitch_deg, self.yaw_deg], degrees=True
        ).as_matrix()
        pose[:3, 3] = [self.x, self.y, self.z]
        return pose


@dataclass(frozen=True)
class DetectorNodeConfig:
    """Settings of the node around the detector (mirrored one-to-one as ROS parameters and YAML)."""

    image_topic: str = setting(
        "image", "image topic (raw: sensor_msgs/Image; compressed: <topic>/compressed)"
    )
    image_transport: str = setting("raw", "image transport", choices=IMAGE_TRANSPORTS)
    camera_info_topic: str = setting("camera_info", "sensor_msgs/CameraInfo topic (used when fx is 0)")
    odometry_topic: str = setting("odometry", "nav_msgs/Odometry topic of the odometry front-end")
    fx: float = setting(0.0, "focal length x at the raw image size (0 = from CameraInfo)", low=0.0, high=_MAX)
    fy: float = setting(0.0, "focal length y at the raw image size (0 = from CameraInfo)", low=0.0, high=_MAX)
    cx: float = setting(0.0, "principal point x at the raw image size", low=0.0, high=_MAX)
    cy: float = setting(0.0, "principal point y at the raw image size", low=0.0, high=_MAX)
    width: int = setting(
        0, "raw image width the intrinsics refer to (0 = from the image)", low=0, high=100000
    )
    height: int = setting(
        0, "raw image height the intrinsics refer to (0 = from the image)", low=0, high=100000
    )
    valid_rows: int = setting(
        0, "rows at and below this raw row are blanked, e.g. a hood (0 = none)", low=0, high=100000
    )
    body_t_camera: Extrinsic = field(default_factory=Extrinsic)
    vocabulary_path: str = setting("", "VLAD vocabulary .npz (empty = the shipped one of the extractor)")
    weights_path: str = setting("", "scorer checkpoint .pt (empty = the shipped one)")
    keyframe_distance_m: float = setting(
        0.5, "odometry path length between keyframes (m)", low=0.001, high=_MAX
    )
    pairing_tolerance_s: float = setting(
        0.05, "largest image/odometry stamp difference of a pair (s)", low=0.0, high=10.0
    )
    pairing_queue_size: int = setting(100, "messages kept per stream while pairing", low=1, high=100000)
    pairing_max_age_s: float = setting(
        1.0,
        "decide an image this much older than the newest stamp once its odometry was silent as long (s)",
        low=0.0,
        high=60.0,
    )
    queue_size: int = setting(
        8, "keyframes waiting for the detector; the oldest is dropped when full", low=1, high=100000
    )
    pipeline: bool = setting(
        True, "extract keyframe k+1 on a second thread while keyframe k is scored and verified"
    )
    map_path: str = setting("", "SQLite map file (empty = in memory); an existing map is reloaded")
    map_min_free_mb: float = setting(
        100.0, "refuse to start when the map's file system has less free space than this (MB)", low=0.0
    )
    map_max_keypoints: int = setting(
        16384,
        "a map entry claiming more keypoints is refused as corrupt before allocation",
        low=1,
        high=10**9,
    )
    max_image_pixels: int = setting(
        50_000_000, "images claiming more pixels are skipped before decoding", low=1, high=10**12
    )
    feature_cache_size: int = setting(
        16, "keyframes whose local features stay in RAM (LRU)", low=0, high=100000
    )
    map_descriptor_dtype: str = setting(
        "float32",
        "precision of float local descriptors in the map (float16 halves it, see README)",
        choices=DESCRIPTOR_DTYPES,
    )
    session: SessionConfig = field(default_factory=SessionConfig)
    clock_jump_back_s: float = setting(
        1.0,
        "the node clock going back by more than this restarts pairing and the session (s)",
        low=1e-9,
        high=1e9,
    )
    device: str = setting("cpu", "torch device of the extractor and scorer (cpu, cuda, cuda:0)")
    num_threads: int = setting(0, "torch and BLAS CPU threads (0 = library defaults)", low=0, high=1024)
    extractor_threads: int = setting(
        2,
        "ONNX Runtime threads of XFeat's network (0 = num_threads); idle ones sleep, so a second one "
        "extracts on the core the scoring stage leaves free",
        low=0,
        high=1024,
    )
    diagnostics_period_s: float = setting(1.0, "period of /diagnostics (s)", low=0.05, high=3600.0)
    markers_period_s: float = setting(
        1.0,
        "least time between two ~/loop_markers messages (s; 0: one per keyframe with closures); the "
        "marker holds every loop closure, so its size grows with the map",
        low=0.0,
        high=3600.0,
    )

    def __post_init__(self) -> None:
        validate(self)


def detector_settings() -> dict[str, Setting]:
    """Return the setting of every ``detector`` parameter (DetectorConfig, then DetectorNodeConfig)."""
    return parameter_settings([DetectorConfig, DetectorNodeConfig])
