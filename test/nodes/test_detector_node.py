"""Tests of the detector node: work queue policy, parameter mirroring, and real rclpy traffic."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from panorama import CROP, WIDTH, circle_pose, panorama, view

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.data.datasets import config_dir
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig, detector_settings
from loopgnn_ros.nodes.param_files import detector_parameter_yaml, load_parameter_file
from loopgnn_ros.nodes.params import flatten, unflatten
from loopgnn_ros.nodes.work_queue import DropOldestQueue

STEPS = 16  # frames per lap
RADIUS = 1.6  # chord 0.62 m > keyframe distance: every frame is a keyframe


def test_queue_drops_oldest_when_full() -> None:
    queue: DropOldestQueue[int] = DropOldestQueue(3)
    assert all(queue.put(i) for i in range(3))
    assert not queue.put(3) and not queue.put(4)
    assert queue.dropped == 2 and len(queue) == 3
    assert [queue.get(0.0), queue.get(0.0), queue.get(0.0)] == [2, 3, 4]  # newest kept, in order
    assert queue.get(0.01) is None
    with pytest.raises(ValueError):
        DropOldestQueue(0)


def test_queue_wakes_consumer_and_closes() -> None:
    queue: DropOldestQueue[str] = DropOldestQueue(2)
    got: list[str | None] = []
    consumer = threading.Thread(target=lambda: got.append(queue.get(5.0)))
    consumer.start()
    queue.put("kf")
    consumer.join(5.0)
    assert got == ["kf"]
    queue.close()
    assert queue.get(5.0) is None


def test_yaml_mirrors_the_dataclasses() -> None:
    configs = [DetectorConfig(), DetectorNodeConfig()]
    declared = {k: v for c in configs for k, v in flatten(c).items()}
    from_yaml = load_parameter_file(config_dir() / "detector.yaml", "detector")
    assert from_yaml == declared
    assert set(detector_settings()) == set(declared)
    # generated from the dataclasses: python -m loopgnn_ros.nodes.param_files
    assert (config_dir() / "detector.yaml").read_text() == detector_parameter_yaml()
    changed = unflatten(DetectorConfig, {**declared, "retrieval.exclude_recent": 3, "scorer": "vlad"})
    assert changed.retrieval.exclude_recent == 3 and changed.scorer == "vlad"
    with pytest.raises(ValueError, match="integer"):
        unflatten(DetectorConfig, {"max_keypoints": "many"})


@pytest.fixture(scope="module")
def pano() -> np.ndarray:
    return panorama(seed=3)


def _detector_params(map_path: Path) -> list[Any]:
    from rclpy.parameter import Parameter

    values: dict[str, Any] = {
        "scorer": "xfeat-ransac",
        "min_verified_score": 0.0,  # every RANSAC-accepted loop: the default threshold is chosen for loopgnn
        "max_keypoints": 512,
        "max_verifications": 3,
        "retrieval.exclude_recent": 8,
        "map_path": str(map_path),
        "image_topic": "/cam/image",
        "camera_info_topic": "/cam/camera_info",
        "odometry_topic": "/odom",
        "queue_size": 100,
        "num_threads": 1,
        "diagnostics_period_s": 0.2,
    }
    return [Parameter(k, value=v) for k, v in values.items()]


def _camera_info(stamp_ns: int) -> Any:
    import msg_adapters as ma

    return ma.intrinsics_to_camera_info(
        CameraIntrinsics(400.0, 400.0, 256.0, 256.0, CROP, CROP), stamp_ns, "cam"
    )


@pytest.mark.ros
@pytest.mark.slow
def test_node_publishes_keyframes_and_loops(
    ros_context: Any, spin_until: Any, tmp_path: Path, pano: np.ndarray
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
    from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image
    from std_srvs.srv import Trigger

    import msg_adapters as ma
    from loopgnn_ros.nodes.detector_node import create_node

    map_path = tmp_path / "map.db"
    node = create_node(
        context=ros_context, parameter_overrides=_detector_params(map_path)
    )  # shipped vocabulary
    peer = rclpy.create_node("detector_test_peer", context=ros_context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub_img = peer.create_publisher(Image, "/cam/image", qos)
    pub_info = peer.create_publisher(CameraInfo, "/cam/camera_info", qos)
    pub_odom = peer.create_publisher(Odometry, "/odom", qos)
    keyframes: list[Any] = []
    closures: list[Any] = []
    diagnostics: list[dict[str, str]] = []
    peer.create_subscription(KeyframeMsg, "/detector/keyframes", keyframes.append, qos)
    peer.create_subscription(LoopClosureMsg, "/detector/loop_closures", closures.append, qos)
    peer.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diagnostics.append({kv.key: kv.value for kv in m.status[0].values}),
        10,
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        assert spin_until(
            executor,
            lambda: (
                pub_img.get_subscription_count() > 0
                and len(peer.get_publishers_info_by_topic("/detector/keyframes")) > 0
            ),
            20.0,
        )
        frames = [(k, k * WIDTH / STEPS) for k in range(STEPS)]  # lap 1
        frames += [(STEPS + k, (k + 0.5) * WIDTH / STEPS) for k in range(STEPS)]  # lap 2, half a step on
        stamp0 = 1_000_000_000_000
        for i, (step, column) in enumerate(frames):
            stamp = stamp0 + i * 200_000_000
            pose = circle_pose(step if i < STEPS else step - STEPS + 0.5, STEPS, RADIUS)
            if i == 5:  # bad inputs: NaN pose, unknown encoding; the node must skip them and go on
                odom = Odometry()
                odom.header = ma.make_header(stamp - 100_000_000, "odom")
                odom.pose.pose.orientation.w = float("nan")
                pub_odom.publish(odom)
                weird = ma.array_to_image_msg(view(pano, 0), stamp_ns=stamp - 90_000_000, frame_id="cam")
                weird.encoding = "weird42"
                pub_img.publish(weird)
            pub_info.publish(_camera_info(stamp))
            pub_odom.publish(_odometry(stamp, pose))
            pub_img.publish(ma.array_to_image_msg(view(pano, column), stamp_ns=stamp, frame_id="cam"))
            spin_until(executor, lambda: False, 0.15)
        assert spin_until(executor, lambda: len(keyframes) >= len(frames), 90.0), (
            f"{len(keyframes)} keyframes"
        )
        assert spin_until(
            executor, lambda: bool(diagnostics) and diagnostics[-1]["keyframes"] == str(len(frames)), 10.0
        )

        ids = [int(k.id) for k in keyframes]
        assert ids == list(range(len(frames)))
        np.testing.assert_allclose(
            ma.keyframe_from_msg(keyframes[3]).pose, circle_pose(3, STEPS, RADIUS), atol=1e-9
        )
        assert keyframes[0].header.frame_id == "odom" and ma.header_stamp_ns(keyframes[0]) == stamp0
        assert closures, "no loop closure published"
        for msg in closures:
            c = ma.loop_closure_from_msg(msg)
            at = c.query_id if c.query_id < STEPS else c.query_id - STEPS + 0.5  # position in steps
            gap = min(abs(at - c.match_id), STEPS - abs(at - c.match_id))
            assert gap <= 1.5, (c.query_id, c.match_id)
            assert c.match_stamp_ns == stamp0 + c.match_id * 200_000_000
        assert len({int(m.query_id) for m in closures if m.query_id >= STEPS}) >= STEPS // 2

        diag = diagnostics[-1]
        assert int(diag["keyframes"]) == len(frames)
        assert int(diag["loop_closures"]) == len(closures)
        assert int(diag["candidates_followed"]) >= 0
        assert diag.get("skipped: invalid odometry pose") == "1"
        assert int(diag["pairing_unmatched"]) + int(diag.get("skipped: bad image", "0")) >= 1
        assert float(diag["latency_total_ms_p95"]) >= float(diag["latency_total_ms_p50"]) > 0.0

        client = peer.create_client(Trigger, "/detector/save_map")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10.0)
        assert future.result().success, future.result().message
    finally:
        executor.remove_node(node)
        executor.remove_node(peer)
        node.shutdown()
        node.destroy_node()
        peer.destroy_node()
        executor.shutdown()

    from loopgnn_ros.core.store import MapStore

    with MapStore(map_path) as store:
        assert len(store) == len(frames) and len(store.closures()) == len(closures)


def _odometry(stamp_ns: int, pose: np.ndarray) -> Any:
    from nav_msgs.msg import Odometry

    import msg_adapters as ma

    odom = Odometry()
    odom.header = ma.make_header(stamp_ns, "odom")
    odom.child_frame_id = "base_link"
    odom.pose.pose = ma.matrix_to_pose_msg(pose)
    return odom
