"""Settings of the ``detector`` node around the detector, and the description of every parameter."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.store import DESCRIPTOR_DTYPES
from loopgnn_ros.nodes.params import ParamSpec

__all__ = ["SPECS", "DetectorNodeConfig", "Extrinsic"]


@dataclass(frozen=True)
class Extrinsic:
    """Camera optical frame in the body frame (``T_body_camera``): translation and roll/pitch/yaw."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll_deg: float = -90.0
    pitch_deg: float = 0.0
    yaw_deg: float = -90.0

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

    image_topic: str = "image"
    image_transport: str = "raw"
    camera_info_topic: str = "camera_info"
    odometry_topic: str = "odometry"
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    width: int = 0
    height: int = 0
    valid_rows: int = 0
    body_t_camera: Extrinsic = field(default_factory=Extrinsic)
    vocabulary_path: str = ""
    weights_path: str = ""
    keyframe_distance_m: float = 0.5
    pairing_tolerance_s: float = 0.05
    pairing_queue_size: int = 100
    pairing_max_age_s: float = 1.0
    queue_size: int = 8
    map_path: str = ""
    feature_cache_size: int = 16
    map_descriptor_dtype: str = "float32"
    device: str = "cpu"
    num_threads: int = 0
    diagnostics_period_s: float = 1.0


_MAX = 1e9
#: description and range of every parameter (DetectorConfig and DetectorNodeConfig)
SPECS: dict[str, ParamSpec] = {
    # detector
    "extractor": ParamSpec("local feature extractor", choices=("xfeat", "orb", "sift", "aliked", "disk")),
    "max_keypoints": ParamSpec("keypoints per image", 16, 16384),
    "image_width": ParamSpec("width images are resized to before extraction (px)", 32, 4096),
    "image_height": ParamSpec("height images are resized to before extraction (px)", 32, 4096),
    "retrieval.retrieval_ratio": ParamSpec("VLAD neighbourhood as a fraction of the map", 0.0, 1.0),
    "retrieval.min_neighbours": ParamSpec("neighbourhood floor (keyframes)", 1, 10000),
    "retrieval.max_neighbours": ParamSpec("neighbourhood cap (keyframes)", 1, 10000),
    "retrieval.exclude_recent": ParamSpec(
        "keyframes just before the query that are never candidates", 0, 1000000
    ),
    "retrieval.exclude_recent_s": ParamSpec(
        "seconds before the query whose keyframes are never candidates", 0.0, _MAX
    ),
    "verification.method": ParamSpec(
        "robust estimator of the fundamental matrix", choices=("magsac", "ransac")
    ),
    "verification.threshold_px": ParamSpec("RANSAC inlier threshold (px)", 0.1, 100.0),
    "verification.confidence": ParamSpec("RANSAC confidence", 0.5, 0.999999),
    "verification.max_iterations": ParamSpec("RANSAC iterations", 10, 1000000),
    "verification.min_matches": ParamSpec("mutual matches needed to try a fundamental matrix", 8, 100000),
    "verification.cosine_threshold": ParamSpec(
        "mutual-match cosine threshold (float descriptors)", -1.0, 1.0
    ),
    "verification.ratio_threshold": ParamSpec("Lowe ratio for euclidean descriptors (0 = off)", 0.0, 1.0),
    "verification.hamming_threshold": ParamSpec("largest Hamming distance of an ORB match", 0, 256),
    "verification.min_inlier_ratio": ParamSpec("inlier ratio a verified loop needs", 0.0, 1.0),
    "scorer": ParamSpec("clique scorer", choices=("loopgnn", "pair-netvlad", "xfeat-ransac", "vlad")),
    "score_threshold": ParamSpec("candidates scoring at least this are verified", 0.0, 1.0),
    "max_verifications": ParamSpec("most candidates verified per keyframe (0 = no limit)", 0, 10000),
    "accept_unverified": ParamSpec("report scores without verification (evaluation only)"),
    "verification_threads": ParamSpec(
        "threads verifying a keyframe's candidates (same result, less latency)", 1, 64
    ),
    "max_closures": ParamSpec("accepted loops kept per keyframe, most inliers first (0 = all)", 0, 10000),
    "max_rotation_deg": ParamSpec(
        "reject loops whose estimated rotation exceeds this (deg; 0 = no limit)", 0.0, 180.0
    ),
    "sequence.depth": ParamSpec(
        "loops accepted for the last this many keyframes guide verification (0 = off)", 0, 100000
    ),
    "sequence.width": ParamSpec(
        "verify candidates within this many ids of a guiding loop's match, whatever their score", 0, 100000
    ),
    "sequence.min_inlier_ratio": ParamSpec("inlier ratio a loop needs to guide", 0.0, 1.0),
    # node
    "image_topic": ParamSpec("image topic (raw: sensor_msgs/Image; compressed: <topic>/compressed)"),
    "image_transport": ParamSpec("image transport", choices=("raw", "compressed")),
    "camera_info_topic": ParamSpec("sensor_msgs/CameraInfo topic (used when fx is 0)"),
    "odometry_topic": ParamSpec("nav_msgs/Odometry topic of the odometry front-end"),
    "fx": ParamSpec("focal length x at the raw image size (0 = from CameraInfo)", 0.0, _MAX),
    "fy": ParamSpec("focal length y at the raw image size (0 = from CameraInfo)", 0.0, _MAX),
    "cx": ParamSpec("principal point x at the raw image size", 0.0, _MAX),
    "cy": ParamSpec("principal point y at the raw image size", 0.0, _MAX),
    "width": ParamSpec("raw image width the intrinsics refer to (0 = from the image)", 0, 100000),
    "height": ParamSpec("raw image height the intrinsics refer to (0 = from the image)", 0, 100000),
    "valid_rows": ParamSpec("rows at and below this raw row are blanked, e.g. a hood (0 = none)", 0, 100000),
    "body_t_camera.x": ParamSpec("camera position x in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.y": ParamSpec("camera position y in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.z": ParamSpec("camera position z in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.roll_deg": ParamSpec("camera optical frame roll in the body frame (deg)", -360.0, 360.0),
    "body_t_camera.pitch_deg": ParamSpec("camera optical frame pitch in the body frame (deg)", -360.0, 360.0),
    "body_t_camera.yaw_deg": ParamSpec("camera optical frame yaw in the body frame (deg)", -360.0, 360.0),
    "vocabulary_path": ParamSpec("VLAD vocabulary .npz (empty = the shipped one of the extractor)"),
    "weights_path": ParamSpec("scorer checkpoint .pt (empty = the shipped one)"),
    "keyframe_distance_m": ParamSpec("odometry path length between keyframes (m)", 0.001, _MAX),
    "pairing_tolerance_s": ParamSpec("largest image/odometry stamp difference of a pair (s)", 0.0, 10.0),
    "pairing_queue_size": ParamSpec("messages kept per stream while pairing", 1, 100000),
    "pairing_max_age_s": ParamSpec(
        "decide an image once it is this much older than the newest stamp (s)", 0.0, 60.0
    ),
    "queue_size": ParamSpec("keyframes waiting for the detector; the oldest is dropped when full", 1, 100000),
    "map_path": ParamSpec("SQLite map file (empty = in memory); an existing map is reloaded"),
    "feature_cache_size": ParamSpec("keyframes whose local features stay in RAM (LRU)", 0, 100000),
    "map_descriptor_dtype": ParamSpec(
        "precision of float local descriptors in the map (float16 halves it, see README)",
        choices=DESCRIPTOR_DTYPES,
    ),
    "device": ParamSpec("torch device of the extractor and scorer (cpu, cuda, cuda:0)"),
    "num_threads": ParamSpec("torch and BLAS CPU threads (0 = library defaults)", 0, 1024),
    "diagnostics_period_s": ParamSpec("period of /diagnostics (s)", 0.05, 3600.0),
}
