"""Settings of the ``pose_graph`` node: :class:`PoseGraphNodeConfig` and the settings of every parameter."""

from __future__ import annotations

import math
from dataclasses import dataclass

from loopgnn_ros.core.posegraph import OUTLIER_GUARDS, ROBUST_KERNELS, PoseGraphConfig
from loopgnn_ros.core.settings import Setting, setting, validate
from loopgnn_ros.nodes.params import parameter_settings

__all__ = ["POSE_GRAPH_CONFIG_SETTINGS", "PoseGraphNodeConfig", "pose_graph_settings"]


@dataclass(frozen=True)
class PoseGraphNodeConfig:
    """Settings of the node around the pose graph."""

    keyframes_topic: str = setting("/detector/keyframes", "loopgnn_interfaces/Keyframe input topic")
    loop_closures_topic: str = setting(
        "/detector/loop_closures", "loopgnn_interfaces/LoopClosure input topic"
    )
    map_frame: str = setting("map", "frame id of the published path and markers")
    map_path: str = setting("", "SQLite file of the graph (restart rebuilds it); empty = in memory")
    trajectory_path: str = setting(
        "pose_graph_trajectory.tum", "TUM file written by the ~/save_trajectory service"
    )
    extrinsic_from_messages: bool = setting(
        True, "adopt the extrinsic carried by LoopClosure messages when it differs from body_t_camera"
    )
    queue_depth: int = setting(1000, "history depth of the RELIABLE input subscriptions", low=1, high=100000)

    def __post_init__(self) -> None:
        validate(self)


def _positive(description: str) -> Setting:
    """Return the setting of a positive finite number (a standard deviation or kernel width)."""
    return Setting(description, low=0.0, high=math.inf, low_open=True, high_open=True)


#: Settings of the PoseGraphConfig fields, with the ranges its ``__post_init__`` checks. They belong in
#: the fields' metadata (``setting(...)``) of PoseGraphConfig, in the pose-graph package's config module.
POSE_GRAPH_CONFIG_SETTINGS: dict[str, Setting] = {
    "robust_kernel": Setting("robust kernel of loop factors", choices=ROBUST_KERNELS),
    "robust_parameter": _positive("kernel parameter in whitened units (huber/cauchy k, dcs phi)"),
    "odometry_sigma_rot": _positive("odometry noise between consecutive keyframes, rotation (rad)"),
    "odometry_sigma_trans": _positive("odometry noise between consecutive keyframes, translation (m)"),
    "use_keyframe_covariance": Setting("odometry noise from the keyframes' covariance increment when valid"),
    "prior_sigma_rot": _positive("prior on the first keyframe, rotation (rad)"),
    "prior_sigma_trans": _positive("prior on the first keyframe, translation (m)"),
    "loop_sigma_rot": _positive("loop closure noise, rotation (rad)"),
    "loop_sigma_trans": _positive("metric loop closure noise, translation (m)"),
    "loop_sigma_direction": _positive("scale-free loop closure noise, translation direction (rad)"),
    "outlier_guard": Setting("outlier guard on loop closures", choices=OUTLIER_GUARDS),
    "gnc_inlier_probability": Setting(
        "chi-square quantile of the per-loop inlier threshold",
        low=0.0,
        high=1.0,
        low_open=True,
        high_open=True,
    ),
    "relinearize_threshold": Setting("iSAM2 relinearisation threshold", low=0.0),
    "relinearize_skip": Setting("iSAM2: relinearise every this many updates", low=1),
    "extra_isam2_updates": Setting("extra iSAM2 iterations after a loop changes the graph", low=0),
    "scale_from_triangulation": Setting(
        "give scale-free loops metric scale by triangulating against odometry"
    ),
    "triangulation_window": Setting(
        "neighbouring loops used for triangulation: max keyframe id distance", low=1
    ),
    "triangulation_min_angle_deg": Setting(
        "minimum angle between the triangulated rays (deg)", low=0.0, high=180.0
    ),
    "triangulation_max_residual_ratio": Setting(
        "max triangulation residual relative to the baseline", low=0.0
    ),
    "max_pending_loops": Setting("loop closures kept while waiting for their keyframes", low=0),
    "body_t_camera": Setting(
        "camera extrinsic T_body_camera, rigid, row-major 4x4 (default: optical frame forward)"
    ),
}


def pose_graph_settings() -> dict[str, Setting]:
    """Return the setting of every ``pose_graph`` parameter (PoseGraphConfig, then PoseGraphNodeConfig)."""
    return parameter_settings(
        [PoseGraphConfig, PoseGraphNodeConfig], extra={PoseGraphConfig: POSE_GRAPH_CONFIG_SETTINGS}
    )
