"""Graceful stops: SIGTERM to the detector and SIGINT to the pose graph mid-run flush both; a restart resumes.

Unlike kill -9 (test_crash_recovery.py), a graceful stop loses nothing and leaves nothing half-done: the
detector finishes and publishes the keyframe it is working on, so its map holds exactly the keyframes it
acknowledged on ``~/keyframes``; the pose graph adds everything it received before closing its file.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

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

import msg_adapters as ma

STEPS = 16
POSE_GRAPH_CODE = "from loopgnn_ros.nodes.pose_graph_node import main; main()"
pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def repo_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))


def _stop(process: Any, sig: signal.Signals) -> str:
    """Send ``sig``, wait for the exit and return the process's output; the exit must be clean."""
    process.send_signal(sig)
    out, err = process.communicate(timeout=120)
    text = out + err
    assert process.returncode == 0, text[-3000:]
    assert "Traceback" not in text and "context is invalid" not in text, text[-3000:]
    return text


def _expect_graph_size(
    io: DetectorIo,
    spin_until: Any,
    graph_size: Any,
    expected: int,
    *,
    graph: Any,
    detector_log: str,
    path: Path,
) -> None:
    """Wait for the pose graph's path to hold ``expected`` keyframes; on a miss, fail with both logs."""
    from loopgnn_ros.core.posegraph import PoseGraph

    if io.wait(spin_until, lambda: graph_size() == expected, 30.0):
        return
    graph_log = _stop(graph, signal.SIGINT)  # its log says where the keyframe went
    with PoseGraph.open(path) as stored:
        ids = stored.keyframe_ids
    pytest.fail(
        f"the pose graph has {graph_size()} of {expected} keyframes (ids {ids}).\n"
        f"pose graph:\n{graph_log[-4000:]}\ndetector:\n{detector_log[-3000:]}"
    )


def test_sigterm_and_sigint_flush_the_map_and_the_graph_and_a_restart_resumes(
    ros_context: Any, ros_process: Any, spin_until: Any, tmp_path: Path, repo_env: None
) -> None:
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from loopgnn_ros.core.posegraph import PoseGraph
    from loopgnn_ros.core.store import MapStore

    pano = panorama(seed=7)
    vocabulary = fit_vocabulary(tmp_path / "vlad_xfeat.npz", pano)
    map_path, graph_path = tmp_path / "map.db", tmp_path / "graph.db"
    detector = detector_args(vocabulary, map_path, pairing_max_age_s=10.0)
    pose_graph = [
        "-c",
        POSE_GRAPH_CODE,
        "--ros-args",
        "-p",
        f"map_path:={graph_path}",
        "-p",
        "publish_tf:=false",
    ]
    io = DetectorIo(ros_context)
    paths: list[Any] = []
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    io.node.create_subscription(PathMsg, "/pose_graph/path", paths.append, latched)
    t0, dt = 9_000_000_000_000, 200_000_000

    def graph_listens() -> bool:  # the pose graph and this test both subscribe to the keyframes
        return io.node.count_subscribers("/detector/keyframes") >= 2

    def graph_size() -> int:
        return len(paths[-1].poses) if paths else 0

    def publish_lap(lap: int) -> None:
        for k in range(STEPS):
            step = k + 0.5 * lap
            stamp = t0 + (lap * STEPS + k) * dt
            io.frame(stamp, circle_pose(step, STEPS, 1.6), view(pano, lap_column(step, STEPS)))
            io.pause(spin_until, 0.02)  # faster than the detector works, even on an idle machine: a backlog

    def acks() -> list[tuple[int, int]]:
        return [(int(k.id), ma.header_stamp_ns(k)) for k in io.keyframes]

    try:
        first_graph = ros_process(pose_graph, cwd=str(REPO))
        first = ros_process(detector, cwd=str(REPO))
        assert io.wait(spin_until, io.connected, 90.0), "the detector did not come up"
        assert io.wait(spin_until, graph_listens, 90.0), "the pose graph does not listen to the detector"
        # the detector's own count of matched subscribers (this test and the graph), from its diagnostics
        assert io.wait(spin_until, lambda: io.diag("keyframe_subscribers") >= 2, 30.0), io.diagnostics[-1:]
        for _ in range(3):
            io.camera_info(t0 - dt)
            io.pause(spin_until, 0.3)
        publish_lap(0)
        assert io.wait(spin_until, lambda: len(io.keyframes) >= 5, 90.0), len(io.keyframes)
        log = _stop(first, signal.SIGTERM)  # mid-run: keyframes still queued, one in work
        io.pause(spin_until, 0.5)
        acked = acks()
        assert 5 <= len(acked) < STEPS, "the stop must come mid-run, with keyframes still queued"
        assert "SIGTERM: stopping the detector" in log and "queued keyframes not processed" in log
        _expect_graph_size(
            io, spin_until, graph_size, len(acked), graph=first_graph, detector_log=log, path=graph_path
        )
        _stop(first_graph, signal.SIGINT)
        with MapStore(map_path) as store:  # exactly the acknowledged keyframes: none lost, none extra
            assert [(kf.id, kf.stamp_ns) for kf in store.keyframes()] == acked
        with PoseGraph.open(graph_path) as graph:
            assert graph.keyframe_ids == [i for i, _ in acked]

        io.keyframes.clear()
        io.diagnostics.clear()
        paths.clear()
        second_graph = ros_process(pose_graph, cwd=str(REPO))
        second = ros_process(detector, cwd=str(REPO))
        assert io.wait(spin_until, lambda: io.diag("map_keyframes", -1) == len(acked), 90.0)
        assert io.wait(spin_until, graph_listens, 90.0), "the pose graph does not listen to the detector"
        assert io.wait(spin_until, lambda: graph_size() == len(acked), 60.0), "the graph was not rebuilt"
        for _ in range(5):
            io.camera_info(t0 - dt)
            io.pause(spin_until, 0.3)
        publish_lap(1)
        assert io.wait(spin_until, lambda: len(io.keyframes) >= STEPS // 2, 120.0), len(io.keyframes)
        assert io.wait(spin_until, lambda: bool(io.closures), 30.0), "no loop against the reloaded map"
        log = _stop(second, signal.SIGINT)
        with MapStore(map_path) as store:  # what the detector acknowledged, in this run and the first
            stored = [(kf.id, kf.stamp_ns) for kf in store.keyframes()]
        assert stored[: len(acked)] == acked
        after = stored[len(acked) :]
        assert io.wait(spin_until, lambda: acks() == after, 30.0), (acks(), stored)
        _expect_graph_size(
            io, spin_until, graph_size, len(stored), graph=second_graph, detector_log=log, path=graph_path
        )
        _stop(second_graph, signal.SIGTERM)
    finally:
        io.node.destroy_node()

    assert after[0][0] == len(acked)  # ids continue, nothing reused
    assert any(int(c.match_id) < len(acked) for c in io.closures)
    with MapStore(map_path) as store:
        assert [(kf.id, kf.stamp_ns) for kf in store.keyframes()] == acked + after
    with PoseGraph.open(graph_path) as graph:
        assert graph.keyframe_ids == [i for i, _ in acked + after]
