"""Crashes: kill -9 of the detector and of the pose graph mid-run; nothing acknowledged is lost on restart."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_io import (
    REPO,
    DetectorIo,
    circle_pose,
    detector_args,
    fit_vocabulary,
    lap_column,
    panorama,
    view,
)

sys.path.insert(0, str(REPO / "test" / "core"))
from posegraph_synth import ate, circle_world, keyframes, loops

import msg_adapters as ma

STEPS = 16
pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def repo_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))


def _acks(io: DetectorIo) -> list[tuple[int, int]]:
    return [(int(k.id), ma.header_stamp_ns(k)) for k in io.keyframes]


def test_detector_kill9_keeps_every_acknowledged_keyframe(
    ros_context: Any, ros_process: Any, spin_until: Any, tmp_path: Path, repo_env: None
) -> None:
    from loopgnn_ros.core.store import MapStore

    pano = panorama(seed=7)
    vocabulary = fit_vocabulary(tmp_path / "vlad_xfeat.npz", pano)
    map_path = tmp_path / "map.db"
    # frames are published 2x faster than their stamps advance: give the pairer room for callback lag
    args = detector_args(vocabulary, map_path, **{"retrieval.exclude_recent": 4, "pairing_max_age_s": 10.0})
    io = DetectorIo(ros_context)
    t0, dt = 9_000_000_000_000, 200_000_000

    def publish_lap(lap: int) -> None:
        for k in range(STEPS):
            step = k + 0.5 * lap
            stamp = t0 + (lap * STEPS + k) * dt
            io.frame(stamp, circle_pose(step, STEPS, 1.6), view(pano, lap_column(step, STEPS)))
            io.pause(spin_until, 0.1)  # faster than the node works: a backlog builds up

    first = ros_process(args, cwd=str(REPO))
    try:
        assert io.wait(spin_until, io.connected, 90.0), "first detector did not come up"
        for _ in range(3):
            io.camera_info(t0 - dt)
            io.pause(spin_until, 0.3)
        publish_lap(0)
        assert io.wait(spin_until, lambda: len(io.keyframes) >= 5, 90.0), len(io.keyframes)
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        io.pause(spin_until, 0.5)  # messages already on the wire
        acked = _acks(io)
        assert 5 <= len(acked) < STEPS, "the kill must come mid-run, with keyframes still queued"
        assert Path(f"{map_path}-wal").stat().st_size > 0  # the commits live in the write-ahead log

        io.keyframes.clear()
        io.diagnostics.clear()
        second = ros_process(args, cwd=str(REPO))
        # the killed process's subscriptions stay discovered until their lease ends, so a matched
        # publisher proves nothing: wait for the new process's own diagnostics instead
        assert io.wait(spin_until, lambda: io.diag("map_keyframes", -1) >= len(acked), 90.0), (
            "restarted detector did not come up"
        )
        reloaded = io.diag("map_keyframes")
        assert reloaded <= len(acked) + 1  # at most the one keyframe stored but never published
        for _ in range(5):  # discovery settles both ways; the node also needs its intrinsics first
            io.camera_info(t0 - dt)
            io.pause(spin_until, 0.3)
        publish_lap(1)
        assert io.wait(spin_until, lambda: len(io.keyframes) >= STEPS // 2, 120.0), (
            f"{len(io.keyframes)} keyframes, diagnostics {io.diagnostics[-1] if io.diagnostics else None}"
        )
        assert io.wait(spin_until, lambda: bool(io.closures), 30.0), "no loop against the reloaded map"
        second.send_signal(signal.SIGINT)
        second.communicate(timeout=30)
    finally:
        io.node.destroy_node()

    after = _acks(io)
    assert after[0][0] == reloaded  # ids continue after the reloaded map, nothing reused
    old_ids = {i for i, _ in acked}
    assert all(int(c.match_id) in old_ids or int(c.match_id) >= reloaded for c in io.closures)
    assert any(int(c.match_id) in old_ids for c in io.closures)  # lap 2 closes loops on lap-1 keyframes
    with MapStore(map_path) as store:  # integrity-checked on open
        stored = {kf.id: kf.stamp_ns for kf in store.keyframes()}
    for kf_id, stamp in acked + after:
        assert stored.get(kf_id) == stamp, f"acknowledged keyframe {kf_id} lost or changed"
    assert sorted(stored) == list(range(len(stored)))


class _GraphIo:
    def __init__(self, context: Any) -> None:
        import rclpy
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.node = rclpy.create_node("hardening_graph_io", context=context)
        qos = QoSProfile(  # the detector's outputs: reliable, transient local
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.pub_kf = self.node.create_publisher(KeyframeMsg, "/crash/keyframes", qos)
        self.pub_loop = self.node.create_publisher(LoopClosureMsg, "/crash/loop_closures", qos)
        self.paths: list[Any] = []
        self.node.create_subscription(PathMsg, "/pose_graph/path", self.paths.append, latched)

    def matched(self) -> bool:
        return self.pub_kf.get_subscription_count() > 0 and self.pub_loop.get_subscription_count() > 0

    def size(self) -> int:
        return len(self.paths[-1].poses) if self.paths else 0

    def positions(self) -> np.ndarray:
        return np.array(
            [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in self.paths[-1].poses]
        )


def test_pose_graph_kill9_rebuilds_from_persisted_factors(
    ros_context: Any, ros_process: Any, spin_until: Any, tmp_path: Path, repo_env: None
) -> None:
    from loopgnn_ros.core.geometry import BODY_T_OPTICAL, make_pose

    n = 20
    gt, odom, stamps = circle_world(n, radius=3.0, lap2_radius=3.4)
    kfs = keyframes(odom, stamps)
    closures = {c.query_id: c for c in loops(gt, stamps, n, metric=False, every=2)}
    args = [
        "-m",
        "loopgnn_ros.nodes.pose_graph_node",
        "--ros-args",
        "-p",
        "keyframes_topic:=/crash/keyframes",
        "-p",
        "loop_closures_topic:=/crash/loop_closures",
        "-p",
        f"map_path:={tmp_path / 'graph.db'}",
    ]
    io = _GraphIo(ros_context)

    def send(upto: range) -> None:
        for kf in (kfs[i] for i in upto):
            io.pub_kf.publish(ma.keyframe_to_msg(kf, frame_id="odom"))
            if kf.id in closures:
                msg = ma.loop_closure_to_msg(closures[kf.id], frame_id="odom", body_t_camera=BODY_T_OPTICAL)
                io.pub_loop.publish(msg)

    split = int(0.7 * len(kfs))  # into the second lap: some loops are in before the crash
    assert any(q < split for q in closures)
    try:
        first = ros_process(args, cwd=str(REPO))
        assert spin_until(io.node, io.matched, 60.0)
        send(range(split))
        assert spin_until(io.node, lambda: io.size() == split, 60.0), io.size()
        spin_until(io.node, lambda: False, 1.0)  # the last loops of the first part are folded in
        before = io.positions()
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        io.paths.clear()
        time.sleep(0.2)
        second = ros_process(args, cwd=str(REPO))
        assert spin_until(io.node, lambda: io.size() == split, 60.0), "restart did not rebuild the graph"
        np.testing.assert_allclose(io.positions(), before, atol=1e-4)
        assert spin_until(io.node, io.matched, 30.0)
        send(range(split, len(kfs)))
        assert spin_until(io.node, lambda: io.size() == len(kfs), 60.0), io.size()
        spin_until(io.node, lambda: False, 1.0)
        optimised = np.array([make_pose(p) for p in io.positions()])
        assert ate(gt, optimised) < 0.7 * ate(gt, np.array([k.pose for k in kfs]))
        second.send_signal(signal.SIGINT)
        second.communicate(timeout=30)
    finally:
        io.node.destroy_node()
