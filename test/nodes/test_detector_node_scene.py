"""The detector node with a whole-image scorer and live vocabulary adaptation, through DDS."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from panorama import CROP, WIDTH, circle_pose, panorama, view

from loopgnn_ros.core.types import CameraIntrinsics

STEPS = 16
RADIUS = 1.6


@pytest.mark.ros
@pytest.mark.slow
def test_calc_scorer_and_vocabulary_adaptation_in_the_node(
    ros_context: Any, spin_until: Any, tmp_path: Path
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image

    import msg_adapters as ma
    from loopgnn_ros.core.store import MapStore
    from loopgnn_ros.nodes.detector_node import create_node

    pano = panorama(seed=5)
    map_path = tmp_path / "map.db"
    values: dict[str, Any] = {
        "scorer": "calc",
        "max_keypoints": 512,
        "vocabulary.adapt_after": 12,
        "retrieval.exclude_recent": 8,
        "map_path": str(map_path),
        "image_topic": "/cam/image",
        "camera_info_topic": "/cam/camera_info",
        "odometry_topic": "/odom",
        "queue_size": 100,
        "num_threads": 1,
        "diagnostics_period_s": 0.2,
    }
    node = create_node(
        context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]
    )
    peer = rclpy.create_node("scene_test_peer", context=ros_context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub_img = peer.create_publisher(Image, "/cam/image", qos)
    pub_info = peer.create_publisher(CameraInfo, "/cam/camera_info", qos)
    pub_odom = peer.create_publisher(Odometry, "/odom", qos)
    keyframes: list[Any] = []
    diagnostics: list[dict[str, str]] = []
    peer.create_subscription(KeyframeMsg, "/detector/keyframes", keyframes.append, qos)
    peer.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diagnostics.append({kv.key: kv.value for kv in m.status[0].values}),
        10,
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    info = CameraIntrinsics(400.0, 400.0, 256.0, 256.0, CROP, CROP)
    n = 2 * STEPS
    try:
        assert spin_until(executor, lambda: pub_img.get_subscription_count() > 0, 20.0)
        stamp0 = 1_000_000_000_000
        for i in range(n):
            stamp = stamp0 + i * 300_000_000
            pub_info.publish(ma.intrinsics_to_camera_info(info, stamp, "cam"))
            odom = Odometry()
            odom.header = ma.make_header(stamp, "odom")
            odom.pose.pose = ma.matrix_to_pose_msg(circle_pose(i % STEPS + 0.5 * (i // STEPS), STEPS, RADIUS))
            pub_odom.publish(odom)
            column = (i % STEPS + 0.5 * (i // STEPS)) * WIDTH / STEPS
            pub_img.publish(ma.array_to_image_msg(view(pano, column), stamp_ns=stamp, frame_id="cam"))
            spin_until(executor, lambda: False, 0.25)
        assert spin_until(executor, lambda: len(keyframes) >= n, 90.0), f"{len(keyframes)} keyframes"
        assert spin_until(
            executor, lambda: bool(diagnostics) and diagnostics[-1]["keyframes"] == str(n), 10.0
        )
        assert [int(k.id) for k in keyframes] == list(range(n))
        assert diagnostics[-1]["vocabulary"] == "adapted", diagnostics[-1]["vocabulary"]
        assert diagnostics[-1]["skipped_total"] == "0"
    finally:
        executor.remove_node(node)
        executor.remove_node(peer)
        node.shutdown()
        node.destroy_node()
        peer.destroy_node()
        executor.shutdown()
    with MapStore(map_path) as store:
        assert len(store) == n
        embeddings = dict(store.embeddings())
        assert sorted(embeddings) == list(range(n))
        assert {e.shape for e in embeddings.values()} == {(1064,)}  # Calc's bottleneck, one per keyframe
        assert store.adapted_vocabulary() is not None
        rows = [row for _, _, row in store.vlad_descriptors()]
        assert len(rows) == n and all(np.isfinite(r).all() for r in rows)
