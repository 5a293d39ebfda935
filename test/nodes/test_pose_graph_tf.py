"""The pose_graph node's ``map → odom`` on ``/tf`` over real Fast DDS (a separate node process)."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.core.geometry import invert
from loopgnn_ros.core.types import Keyframe, LoopClosure

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from posegraph_synth import circle_world, keyframes, loops

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
N = 20
ARGS = [
    "-m",
    "loopgnn_ros.nodes.pose_graph_node",
    "--ros-args",
    "-p",
    "keyframes_topic:=/tf_test/keyframes",
    "-p",
    "loop_closures_topic:=/tf_test/loop_closures",
    "-p",
    "map_frame:=world_corrected",
    "-p",
    "odom_frame:=vio_odom",
]


class _Io:
    """Publishes keyframes and loop closures; records /tf and the pose graph's Path."""

    def __init__(self, context: Any) -> None:
        import rclpy
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        self.node = rclpy.create_node("tf_test_io", context=context)
        qos = QoSProfile(  # the detector's outputs: reliable, transient local
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.pub_kf = self.node.create_publisher(KeyframeMsg, "/tf_test/keyframes", qos)
        self.pub_loop = self.node.create_publisher(LoopClosureMsg, "/tf_test/loop_closures", qos)
        self.paths: list[Any] = []
        self.tf: list[Any] = []
        self.node.create_subscription(PathMsg, "/pose_graph/path", self.paths.append, latched)
        self.node.create_subscription(TFMessage, "/tf", self.tf.append, QoSProfile(depth=100))

    def matched(self) -> bool:
        return self.pub_kf.get_subscription_count() > 0 and self.pub_loop.get_subscription_count() > 0

    def send(self, items: list[Keyframe] | list[LoopClosure]) -> None:
        import msg_adapters as ma

        for item in items:
            if isinstance(item, Keyframe):
                self.pub_kf.publish(ma.keyframe_to_msg(item, frame_id="vio_odom"))
            else:
                self.pub_loop.publish(ma.loop_closure_to_msg(item, frame_id="vio_odom"))

    def correction(self) -> np.ndarray | None:
        """Return the newest map -> odom received, checking its frames."""
        import msg_adapters as ma

        if not self.tf:
            return None
        (transform,) = self.tf[-1].transforms
        assert (transform.header.frame_id, transform.child_frame_id) == ("world_corrected", "vio_odom")
        return ma.transform_stamped_to_matrix(transform)

    def path_correction(self, kfs: list[Keyframe]) -> np.ndarray | None:
        """Return the newest Path's last optimised pose composed with the inverse odometry pose."""
        import msg_adapters as ma

        if not self.paths or len(self.paths[-1].poses) != len(kfs):
            return None
        map_body = ma.pose_msg_to_matrix(self.paths[-1].poses[-1].pose)
        return map_body @ invert(kfs[-1].pose)


def _settled(io: _Io, spin_until: Any) -> bool:
    """Return True once no new Path arrived for 2.5 s (every loop closure is in; paths come once a second)."""
    count = len(io.paths)
    spin_until(io.node, lambda: len(io.paths) > count, timeout_s=2.5)
    return len(io.paths) == count


def _start(ros_process: Any, monkeypatch: pytest.MonkeyPatch, *extra: str) -> Any:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    return ros_process([*ARGS, *extra], cwd=str(REPO))


def test_map_to_odom_is_the_optimised_pose_after_the_inverse_odometry(
    ros_context, ros_process, spin_until, monkeypatch: pytest.MonkeyPatch
) -> None:
    gt, odom, stamps = circle_world(N, radius=3.0, lap2_radius=3.4)
    kfs = keyframes(odom, stamps)
    closures = loops(gt, stamps, N, metric=False, every=2)
    process = _start(ros_process, monkeypatch)
    io = _Io(ros_context)
    try:
        assert spin_until(io.node, io.matched, timeout_s=60.0), process.poll()
        io.send(kfs)
        assert spin_until(io.node, lambda: io.path_correction(kfs) is not None, timeout_s=30.0)
        # Odometry only: the map is the odometry frame (the first keyframe anchors the graph).
        assert spin_until(io.node, lambda: io.correction() is not None, timeout_s=10.0)
        np.testing.assert_allclose(io.correction(), np.eye(4), atol=1e-6)
        io.send(closures)

        assert spin_until(io.node, lambda: _settled(io, spin_until), timeout_s=60.0)
        tf, path = io.correction(), io.path_correction(kfs)
        assert tf is not None and path is not None
        np.testing.assert_allclose(tf, path, atol=1e-6)
        correction = io.correction()
        assert correction is not None
        # The loops pull lap 2 back to the first circle: a real correction, not the identity.
        assert np.linalg.norm(correction[:3, 3]) > 0.1
        # Re-sent on the node's timer, stamped with its clock: listeners can look it up at any time.
        count, stamp = len(io.tf), io.tf[-1].transforms[0].header.stamp
        assert spin_until(io.node, lambda: len(io.tf) >= count + 5, timeout_s=10.0)
        later = io.tf[-1].transforms[0].header.stamp
        assert (later.sec, later.nanosec) > (stamp.sec, stamp.nanosec)
        np.testing.assert_allclose(io.correction(), correction, atol=1e-12)
    finally:
        io.node.destroy_node()


def test_publish_tf_false_sends_nothing(ros_context, ros_process, spin_until, monkeypatch) -> None:
    _gt, odom, stamps = circle_world(N, radius=3.0, lap2_radius=3.4)
    kfs = keyframes(odom, stamps)
    process = _start(ros_process, monkeypatch, "-p", "publish_tf:=false")
    io = _Io(ros_context)
    try:
        assert spin_until(io.node, io.matched, timeout_s=60.0), process.poll()
        io.send(kfs)
        assert spin_until(io.node, lambda: io.path_correction(kfs) is not None, timeout_s=30.0)
        spin_until(io.node, lambda: False, timeout_s=1.0)
        assert io.tf == []
    finally:
        io.node.destroy_node()
