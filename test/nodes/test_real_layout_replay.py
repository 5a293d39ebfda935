"""Real-layout bags through `replay` into the `detector` node, each with its shipped parameter file.

The nclt2ros-style bag has zero image header stamps and no camera_info (the node takes the intrinsics of
config/nclt.yaml, and `replay` stamps the images with their bag time); the `loopgnn convert` bag comes
from a raw session; the TD2-style bag carries camera_info (config/td2.yaml).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
import real_layouts as rl

from loopgnn_ros.cli import main
from loopgnn_ros.data.datasets import config_dir
from loopgnn_ros.nodes.param_files import load_parameter_file
from loopgnn_ros.nodes.replay_node import ReplayOptions, replay

FRAMES = 16


def _bag(kind: str, tmp_path: Path) -> tuple[Path, str]:
    if kind == "nclt2ros":
        rl.write_nclt2ros_bag(tmp_path / "nclt2ros.bag", frames=FRAMES)
        return tmp_path / "nclt2ros.bag", "nclt"
    if kind == "td2":
        rl.write_td2_bag(tmp_path / "td2.bag", frames=FRAMES)
        return tmp_path / "td2.bag", "td2"
    rl.write_nclt_session(tmp_path / "session", frames=FRAMES)
    out = tmp_path / "converted"
    assert main(["convert", "nclt", str(tmp_path / "session"), "--out", str(out), "--no-progress"]) == 0
    return out, "nclt"


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["nclt2ros", "converted", "td2"])
def test_replayed_real_layout_reaches_the_detector(
    ros_context: Any, spin_until: Any, tmp_path: Path, kind: str
) -> None:
    import rclpy
    from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    import msg_adapters as ma
    from loopgnn_ros.nodes.detector_node import create_node

    bag, dataset = _bag(kind, tmp_path)
    params = load_parameter_file(config_dir() / f"{dataset}.yaml", "detector")
    params.update(
        scorer="vlad", max_keypoints=256, num_threads=1, queue_size=64, map_path=str(tmp_path / "m.db")
    )
    node = create_node(
        context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
    )
    peer = rclpy.create_node("real_layout_peer", context=ros_context)
    keyframes: list[Any] = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    peer.create_subscription(KeyframeMsg, "/detector/keyframes", keyframes.append, qos)
    player = rclpy.create_node("replay", context=ros_context)
    options = ReplayOptions(bag=bag, rate=2.0, progress=False, wait_subscribers_s=20.0)
    thread = threading.Thread(target=lambda: replay(player, options))
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (node, peer):
        executor.add_node(n)
    thread.start()
    try:
        assert spin_until(executor, lambda: not thread.is_alive() and len(keyframes) >= FRAMES, 120.0), (
            f"{len(keyframes)} keyframes of {FRAMES}"
        )
    finally:
        thread.join(30.0)
        executor.remove_node(node)
        node.shutdown()
        node.destroy_node()
        player.destroy_node()
        peer.destroy_node()
        executor.shutdown()
    stamps = [ma.header_stamp_ns(k) for k in keyframes]
    assert [int(k.id) for k in keyframes] == list(range(FRAMES))
    assert stamps == [int(u) * 1000 for u in rl.drive(FRAMES).utimes[::4]]  # image times, never zero
