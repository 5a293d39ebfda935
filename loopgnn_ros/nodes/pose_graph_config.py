"""Settings of the ``pose_graph`` node: :class:`PoseGraphNodeConfig` and the settings of every parameter."""

from __future__ import annotations

from dataclasses import dataclass, field

from loopgnn_ros.core.posegraph import PoseGraphConfig
from loopgnn_ros.core.sessions import SessionConfig
from loopgnn_ros.core.settings import Setting, setting, validate
from loopgnn_ros.nodes.params import parameter_settings

__all__ = ["PoseGraphNodeConfig", "pose_graph_settings"]


@dataclass(frozen=True)
class PoseGraphNodeConfig:
    """Settings of the node around the pose graph."""

    keyframes_topic: str = setting("/detector/keyframes", "loopgnn_interfaces/Keyframe input topic")
    loop_closures_topic: str = setting(
        "/detector/loop_closures", "loopgnn_interfaces/LoopClosure input topic"
    )
    map_frame: str = setting("map", "frame id of the published path and markers, parent of map -> odom")
    odom_frame: str = setting(
        "odom", "odometry frame of the keyframe poses, child of the map -> odom transform"
    )
    publish_tf: bool = setting(True, "publish the map -> odom correction on /tf (tf2_msgs/TFMessage)")
    tf_period_s: float = setting(
        0.05,
        "period of the map -> odom broadcast, stamped with the node clock (0 = on graph updates only)",
        low=0.0,
        high=10.0,
    )
    map_path: str = setting("", "SQLite file of the graph (restart rebuilds it); empty = in memory")
    map_min_free_mb: float = setting(
        10.0, "refuse to start when the graph file's file system has less free space than this (MB)", low=0.0
    )
    session: SessionConfig = field(default_factory=SessionConfig)
    trajectory_path: str = setting(
        "pose_graph_trajectory.tum", "TUM file written by the ~/save_trajectory service"
    )
    extrinsic_from_messages: bool = setting(
        True, "adopt the extrinsic carried by LoopClosure messages when it differs from body_t_camera"
    )
    queue_depth: int = setting(1000, "history depth of the RELIABLE input subscriptions", low=1, high=100000)
    transient_local_inputs: bool = setting(
        True,
        "TRANSIENT_LOCAL input subscriptions: a graph that starts after the detector still receives the "
        "detector's last 1000 keyframes and closures; false to listen to VOLATILE publishers",
    )
    max_queued_loops: int = setting(
        1000,
        "loop closures waiting for the graph; the oldest is dropped when full (see /diagnostics)",
        low=1,
        high=1000000,
    )
    diagnostics_period_s: float = setting(1.0, "period of /diagnostics (s)", low=0.05, high=3600.0)
    path_period_s: float = setting(
        1.0,
        "least time between two publications of ~/path and ~/graph_markers (s; 0: after every update); "
        "a path holds every keyframe, so its cost grows with the map",
        low=0.0,
        high=3600.0,
    )

    def __post_init__(self) -> None:
        validate(self)


def pose_graph_settings() -> dict[str, Setting]:
    """Return the setting of every ``pose_graph`` parameter (PoseGraphConfig, then PoseGraphNodeConfig)."""
    return parameter_settings([PoseGraphConfig, PoseGraphNodeConfig])
