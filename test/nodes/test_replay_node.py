"""Tests of `replay`: ROS 1 and ROS 2 bags come out as live topics, intact, paced, with /clock."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.types import StampedPose
from loopgnn_ros.data.datasets import load_dataset_config
from loopgnn_ros.data.writer import BagWriter
from loopgnn_ros.nodes.replay_node import ReplayOptions, build_parser, detect_dataset, replay

T0 = 1_700_000_000_000_000_000
N = 6
PERIOD_NS = 100_000_000


def _image(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    return rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)


def _write_bag(path: Path, fmt: str) -> Path:
    import msg_adapters as ma

    topics = load_dataset_config("td2").topics
    with BagWriter(path, fmt) as writer:
        factory = ma.TypestoreFactory(writer.typestore)
        writer.add_topic(topics.image, "sensor_msgs/msg/Image")
        writer.add_topic(topics.odometry, "nav_msgs/msg/Odometry")
        writer.add_topic("/unrelated", "nav_msgs/msg/Odometry")
        for i in range(N):
            stamp = T0 + i * PERIOD_NS
            pose = StampedPose(stamp, make_pose([i, 0.5 * i, 0.0]))
            img = ma.array_to_image_msg(_image(i), stamp_ns=stamp, frame_id="cam", factory=factory)
            writer.write(topics.image, stamp, img)
            odom = ma.stamped_pose_to_odometry(pose, frame_id="odom", factory=factory)
            writer.write(topics.odometry, stamp, odom)
            writer.write("/unrelated", stamp, odom)
    return path


def test_parser_and_dataset_detection() -> None:
    args = build_parser().parse_args(["x.bag", "--rate", "2", "--start", "1.5", "--duration", "3"])
    assert (args.rate, args.start, args.duration, args.dataset) == (2.0, 1.5, 3.0, None)
    assert detect_dataset([load_dataset_config("nclt").topics.image, "/tf"]) == "nclt"
    with pytest.raises(ValueError, match="--dataset"):
        detect_dataset(["/tf"])


@pytest.mark.ros
@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3"])
def test_replay_publishes_bag_topics(ros_context: Any, spin_until: Any, tmp_path: Path, fmt: str) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    import msg_adapters as ma

    bag = _write_bag(tmp_path / ("bag.bag" if fmt == "ros1" else "bag"), fmt)
    topics = load_dataset_config("td2").topics
    listener = rclpy.create_node("replay_listener", context=ros_context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    images: list[Any] = []
    odoms: list[Any] = []
    clocks: list[int] = []
    listener.create_subscription(Image, topics.image, images.append, qos)
    listener.create_subscription(Odometry, topics.odometry, odoms.append, qos)
    listener.create_subscription(Clock, "/clock", lambda m: clocks.append(ma.stamp_to_ns(m.clock)), 100)
    player = rclpy.create_node("replay", context=ros_context)
    options = ReplayOptions(bag=bag, rate=2.0, start_s=0.1, progress=False, wait_subscribers_s=20.0)
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(replay(player, options)))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(listener)
    started = time.monotonic()
    thread.start()
    try:
        assert spin_until(executor, lambda: not thread.is_alive() and len(images) >= N - 1, 30.0)
        spin_until(executor, lambda: len(odoms) >= N - 1, 5.0)
    finally:
        thread.join(30.0)
        executor.shutdown()
        player.destroy_node()
        listener.destroy_node()
    assert result == [2 * (N - 1)]  # image + odometry from 0.1 s on; /unrelated is not replayed
    assert [ma.header_stamp_ns(m) for m in images] == [T0 + i * PERIOD_NS for i in range(1, N)]
    for msg in images:
        i = (ma.header_stamp_ns(msg) - T0) // PERIOD_NS
        np.testing.assert_array_equal(ma.decode_image_msg(msg), _image(int(i)))
    last = ma.odometry_to_stamped_pose(odoms[-1])
    np.testing.assert_allclose(last.pose[:3, 3], [N - 1, 0.5 * (N - 1), 0.0])
    assert clocks and clocks == sorted(clocks) and clocks[-1] == T0 + (N - 1) * PERIOD_NS
    assert time.monotonic() - started >= (N - 2) * PERIOD_NS / 1e9 / options.rate  # paced, not dumped


@pytest.mark.ros
def test_replay_names_unheard_topics_and_what_the_nodes_wait_on(
    ros_context: Any, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    bag = _write_bag(tmp_path / "bag.bag", "ros1")
    idle = rclpy.create_node("detector", context=ros_context)  # a detector started without config/td2.yaml
    idle.create_subscription(
        Image, "/image", lambda _: None, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
    )
    player = rclpy.create_node("replay", context=ros_context)
    try:
        with caplog.at_level("INFO", logger="loopgnn_ros.nodes.replay_node"):
            replay(player, ReplayOptions(bag=bag, rate=10.0, progress=False, wait_subscribers_s=3.0))
    finally:
        player.destroy_node()
        idle.destroy_node()
    topics = load_dataset_config("td2").topics
    warning = next(r.getMessage() for r in caplog.records if "nobody subscribes" in r.getMessage())
    assert topics.image in warning and topics.odometry in warning, warning
    assert "/detector subscribes to /image" in warning and "config/td2.yaml" in warning, warning
