"""Bags as a VIO front-end's topics look: the synthetic td2 sequence renamed and re-framed.

The source is the demo's synthetic td2 bag (ROS 1; odometry ``odom -> base_link`` of the vehicle base,
camera ``T_base_camera`` of config/datasets/td2.yaml). Each :class:`Frontend` gets a ROS 2 bag with its
camera topics (raw, or compressed on ``<image>/compressed``), its camera_info topic, and its odometry:
the pose of *its* body (the IMU for OpenVINS / VINS-Fusion, the camera in REP-103 axes for the ORB-SLAM3
wrapper) in its odometry frame, re-expressed so that the front-end file's ``body_t_camera`` is the true
camera extrinsic, stamped late by the front-end's latency. The ground truth stays the base's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from loopgnn_ros.core.geometry import invert
from loopgnn_ros.data.datasets import config_dir, load_dataset_config
from loopgnn_ros.data.writer import BagWriter
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig
from loopgnn_ros.nodes.param_files import load_parameter_file
from loopgnn_ros.nodes.params import unflatten

GROUND_TRUTH = "/ground_truth"


@dataclass(frozen=True)
class Frontend:
    """How one front-end's recording looks."""

    name: str
    odom_frame: str
    child_frame: str
    latency_ns: int = 0  # odometry stamped this long after the image it belongs to

    def node_config(self) -> DetectorNodeConfig:
        """Return the detector settings of the shipped config/frontends/<name>.yaml."""
        values = load_parameter_file(config_dir() / "frontends" / f"{self.name}.yaml", "detector")
        return unflatten(DetectorNodeConfig, values)


FRONTENDS = {
    "openvins": Frontend("openvins", "global", "imu"),
    "vins_fusion": Frontend("vins_fusion", "world", "world"),
    # the wrapper stamps odometry when tracking ends: 120 ms late, beyond the default 50 ms pairing
    "orb_slam3": Frontend("orb_slam3", "odom", "base_link", latency_ns=120_000_000),
}


def write_frontend_bag(source: Path, frontend: Frontend, out: Path) -> tuple[Path, Path]:
    """Write the front-end's bag of ``source`` to ``out``; return it and a dataset YAML for ``replay``."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    import msg_adapters as ma

    td2 = load_dataset_config("td2")
    cfg = frontend.node_config()
    base_t_body = td2.body_t_camera @ invert(cfg.body_t_camera.matrix())
    compressed = cfg.image_transport == "compressed"
    image_topic = f"{cfg.image_topic}/compressed" if compressed else cfg.image_topic
    store = get_typestore(Stores.ROS2_JAZZY)
    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with AnyReader([source], default_typestore=store) as reader, BagWriter(out, "ros2-sqlite3") as bag:
        factory = ma.TypestoreFactory(bag.typestore)
        bag.add_topic(image_topic, image_type)
        bag.add_topic(cfg.camera_info_topic, "sensor_msgs/msg/CameraInfo")
        bag.add_topic(cfg.odometry_topic, "nav_msgs/msg/Odometry")
        bag.add_topic(GROUND_TRUTH, "nav_msgs/msg/Odometry")
        for conn, stamp, raw in reader.messages():
            data = raw if reader.is2 else store.ros1_to_cdr(raw, conn.msgtype)
            msg = bag.typestore.deserialize_cdr(data, conn.msgtype)
            if conn.topic == td2.topics.image:
                if compressed:
                    msg = ma.array_to_compressed_msg(
                        ma.image_msg_to_array(msg),
                        stamp_ns=ma.header_stamp_ns(msg),
                        frame_id=msg.header.frame_id,
                        fmt="jpeg",
                        factory=factory,
                    )
                bag.write(image_topic, stamp, msg)
            elif conn.topic == td2.topics.camera_info:
                bag.write(cfg.camera_info_topic, stamp, msg)
            elif conn.topic == td2.topics.odometry:
                odom = _body_odometry(msg, base_t_body, frontend, factory)
                bag.write(cfg.odometry_topic, stamp + frontend.latency_ns, odom)
            elif conn.topic == td2.topics.ground_truth:
                bag.write(GROUND_TRUTH, stamp, msg)
    dataset = yaml.safe_load((config_dir() / "datasets" / "td2.yaml").read_text())
    dataset.update(name=f"frontend_{frontend.name}", bag_format="ros2")
    dataset["topics"] = {
        "image": cfg.image_topic,
        "camera_info": cfg.camera_info_topic,
        "odometry": cfg.odometry_topic,
        "ground_truth": GROUND_TRUTH,
    }
    dataset_yaml = out.parent / f"{frontend.name}_dataset.yaml"
    dataset_yaml.write_text(yaml.safe_dump(dataset))
    return out, dataset_yaml


def _body_odometry(msg: Any, base_t_body: np.ndarray, frontend: Frontend, factory: Any) -> Any:
    """Return the base odometry as the front-end's: its body pose in its frame, stamped late."""
    import msg_adapters as ma
    from loopgnn_ros.core.types import StampedPose

    odom_t_base = ma.pose_msg_to_matrix(msg.pose.pose)
    stamp = ma.header_stamp_ns(msg) + frontend.latency_ns
    pose = StampedPose(stamp_ns=stamp, pose=odom_t_base @ base_t_body)
    return ma.stamped_pose_to_odometry(
        pose, frame_id=frontend.odom_frame, child_frame_id=frontend.child_frame, factory=factory
    )
