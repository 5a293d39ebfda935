"""The parameter sets shipped beside the defaults: one per dataset (``config/<dataset>.yaml``) and the demo's.

A dataset set holds what the nodes must know about a dataset's bags (topics, hood rows, camera extrinsic,
keyframe spacing, pairing tolerance, retrieval ratio, bag time) and is derived from
``config/datasets/<dataset>.yaml``, the file the bag readers and the synthetic presets read, so the nodes
and the offline pipeline cannot disagree. The demo set holds the demo's departures from the node
defaults, each with its reason (:data:`DEMO_DETECTOR`). ``param_files`` writes both as ROS 2 parameter
files.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from loopgnn_ros.nodes.params import ParamValue

if TYPE_CHECKING:
    from loopgnn_ros.data.datasets import DatasetConfig

__all__ = [
    "DEMO_DETECTOR",
    "USE_SIM_TIME_NOTE",
    "dataset_detector_values",
    "dataset_pose_graph_values",
]

#: the note of ``use_sim_time`` (rclpy's own parameter, so it has no setting of ours)
USE_SIM_TIME_NOTE = "run on the bag's time: `replay` publishes /clock"

#: the demo's detector settings that differ from the node defaults: value and why
DEMO_DETECTOR: dict[str, tuple[ParamValue, str]] = {
    "max_rotation_deg": (30.0, "the ground-truth loop definition's rotation limit"),
    "num_threads": (1, "one torch/BLAS thread: three processes share two cores"),
}


def dataset_detector_values(dataset: DatasetConfig) -> dict[str, ParamValue]:
    """Return the ``detector`` parameters a dataset's bags need (checked against the node's settings).

    Raises:
        ValueError: if a derived value is outside its parameter's range.
    """
    from scipy.spatial.transform import Rotation

    from loopgnn_ros.core.detector import DetectorConfig
    from loopgnn_ros.nodes.detector_config import DetectorNodeConfig, Extrinsic
    from loopgnn_ros.nodes.params import flatten

    pose = dataset.body_t_camera
    roll, pitch, yaw = Rotation.from_matrix(pose[:3, :3]).as_euler("xyz", degrees=True)
    node = DetectorNodeConfig(
        image_topic=dataset.topics.image,
        camera_info_topic=dataset.topics.camera_info,
        odometry_topic=dataset.topics.odometry,
        valid_rows=dataset.valid_rows if dataset.valid_rows < dataset.height else 0,
        body_t_camera=Extrinsic(
            x=float(pose[0, 3]),
            y=float(pose[1, 3]),
            z=float(pose[2, 3]),
            roll_deg=round(float(roll), 9),
            pitch_deg=round(float(pitch), 9) + 0.0,
            yaw_deg=round(float(yaw), 9),
        ),
        keyframe_distance_m=dataset.keyframe_distance_m,
        pairing_tolerance_s=dataset.pairing_tolerance_ns / 1e9,
    )
    if dataset.intrinsics_source == "config":  # bags without camera_info: the intrinsics travel as parameters
        intr = dataset.intrinsics
        node = replace(
            node, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy, width=intr.width, height=intr.height
        )
    values = flatten(node)
    keep: tuple[str, ...] = ("image_topic", "image_transport", "camera_info_topic", "odometry_topic", "fx")
    if dataset.intrinsics_source == "config":
        keep += ("fy", "cx", "cy", "width", "height")
    keep += ("valid_rows",)
    out: dict[str, ParamValue] = {name: values[name] for name in keep}
    out.update({name: v for name, v in values.items() if name.startswith("body_t_camera.")})
    out["keyframe_distance_m"] = values["keyframe_distance_m"]
    out["pairing_tolerance_s"] = values["pairing_tolerance_s"]
    out["retrieval.retrieval_ratio"] = dataset.retrieval_ratio
    default = DetectorConfig()
    if (dataset.prepare_width, dataset.prepare_height) != (default.image_width, default.image_height):
        out["image_width"], out["image_height"] = dataset.prepare_width, dataset.prepare_height
    return out


def dataset_pose_graph_values(dataset: DatasetConfig) -> dict[str, ParamValue]:
    """Return the ``pose_graph`` parameters of a dataset: its camera extrinsic and the map frame.

    Raises:
        ValueError: if the extrinsic is not a rigid transform.
    """
    from loopgnn_ros.core.posegraph import PoseGraphConfig

    matrix = tuple(round(float(v), 12) + 0.0 for v in dataset.body_t_camera.ravel())
    config = PoseGraphConfig(body_t_camera=matrix)
    return {"body_t_camera": list(config.body_t_camera), "map_frame": "map"}
