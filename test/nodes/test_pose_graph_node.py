"""The pose_graph node over real Fast DDS: keyframes and loop closures in, optimised Path out."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, make_pose
from loopgnn_ros.core.posegraph import PoseGraphConfig
from loopgnn_ros.core.types import Keyframe, LoopClosure
from loopgnn_ros.nodes.param_files import load_parameter_file, pose_graph_parameter_yaml
from loopgnn_ros.nodes.params import flatten
from loopgnn_ros.nodes.pose_graph_config import PoseGraphNodeConfig, pose_graph_settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from posegraph_synth import ate, circle_world, keyframes, loops

REPO = Path(__file__).resolve().parents[2]
N = 20


def test_yaml_mirrors_the_configs() -> None:
    params = load_parameter_file(REPO / "config" / "pose_graph.yaml", "pose_graph")
    defaults = {**flatten(PoseGraphConfig()), **flatten(PoseGraphNodeConfig())}
    assert set(params) == set(defaults) == set(pose_graph_settings())
    for name, value in defaults.items():
        assert (
            params[name] == pytest.approx(value) if isinstance(value, float | list) else params[name] == value
        )
    # generated from the dataclasses: python -m loopgnn_ros.nodes.param_files
    assert (REPO / "config" / "pose_graph.yaml").read_text() == pose_graph_parameter_yaml()


def _world() -> tuple[np.ndarray, list[Keyframe], list[LoopClosure]]:
    gt, odom, stamps = circle_world(N, radius=3.0, lap2_radius=3.4)
    return gt, keyframes(odom, stamps), loops(gt, stamps, N, metric=False, every=2)


def _offline_ate(gt: np.ndarray, kfs: list[Keyframe], closures: list[LoopClosure]) -> float:
    """ATE of the core PoseGraph fed directly (the node must agree up to arrival order)."""
    from loopgnn_ros.core.posegraph import PoseGraph

    graph = PoseGraph()
    for kf in kfs:
        graph.add_keyframe(kf)
    for closure in closures:
        graph.add_loop(closure)
    return ate(gt, graph.estimate())


class _Io:
    """Test-side node: publishes Keyframe/LoopClosure messages and records the pose graph's Path."""

    def __init__(self, context: Any, prefix: str, *, kept: bool = True) -> None:
        import rclpy
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger
        from visualization_msgs.msg import MarkerArray

        self.node = rclpy.create_node("pose_graph_test_io", context=context)
        durability = DurabilityPolicy.TRANSIENT_LOCAL if kept else DurabilityPolicy.VOLATILE  # the detector's
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.pub_kf = self.node.create_publisher(KeyframeMsg, f"{prefix}/keyframes", qos)
        self.pub_loop = self.node.create_publisher(LoopClosureMsg, f"{prefix}/loop_closures", qos)
        self.paths: list[Any] = []
        self.markers: list[Any] = []
        self.node.create_subscription(PathMsg, "/pose_graph/path", self.paths.append, latched)
        self.node.create_subscription(MarkerArray, "/pose_graph/graph_markers", self.markers.append, latched)
        self.save = self.node.create_client(Trigger, "/pose_graph/save_trajectory")

    def matched(self) -> bool:
        return self.pub_kf.get_subscription_count() > 0 and self.pub_loop.get_subscription_count() > 0

    def keyframe(self, kf: Keyframe, *, nan: bool = False) -> None:
        import msg_adapters as ma

        msg = ma.keyframe_to_msg(kf, frame_id="odom")
        if nan:
            msg.pose.position.x = math.nan
        self.pub_kf.publish(msg)

    def loop(self, closure: LoopClosure, ext: np.ndarray = BODY_T_OPTICAL, *, nan: bool = False) -> None:
        import msg_adapters as ma

        msg = ma.loop_closure_to_msg(closure, frame_id="odom", body_t_camera=ext)
        if nan:
            msg.relative_pose.orientation.w = math.nan
        self.pub_loop.publish(msg)

    def path_size(self) -> int:
        return len(self.paths[-1].poses) if self.paths else 0


def _positions(path_msg: Any) -> np.ndarray:
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path_msg.poses])


@pytest.mark.ros
def test_node_optimises_over_dds(ros_context, spin_until, tmp_path: Path) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from loopgnn_ros.nodes.pose_graph_node import create_node

    gt, kfs, closures = _world()
    tum = tmp_path / "out" / "traj.tum"
    node = create_node(
        context=ros_context,
        parameter_overrides=[
            Parameter("keyframes_topic", value="/test/keyframes"),
            Parameter("loop_closures_topic", value="/test/loop_closures"),
            Parameter("trajectory_path", value=str(tum)),
        ],
    )
    io = _Io(ros_context, "/test")
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(io.node)
    try:
        assert spin_until(executor, io.matched, timeout_s=20.0)
        early = closures[-1]
        io.loop(early)  # its query keyframe is not there yet: buffered
        by_query = {c.query_id: c for c in closures[:-1]}
        for kf in kfs:
            io.keyframe(kf, nan=kf.id == 5)  # keyframe 5 arrives as NaN: a counted skip ...
            if kf.id == 5:
                io.keyframe(kf)  # ... and then valid
            if kf.id in by_query:
                io.loop(by_query[kf.id])
        io.loop(closures[0], nan=True)
        assert spin_until(
            executor, lambda: node.graph.stats.loops == len(closures) and io.path_size() == len(kfs), 30.0
        ), (node.graph.stats, io.path_size(), node.skipped, node.diagnostics_values())
        assert spin_until(executor, lambda: node.skipped["invalid_loop_closure"] == 1, 10.0)
        assert node.skipped["invalid_keyframe"] == 1
        assert node.graph.pending_loops == 0
        positions = _positions(io.paths[-1])
        est = node.graph.estimate()
        np.testing.assert_allclose(positions, [est[k][:3, 3] for k in range(len(kfs))], atol=1e-9)
        odom = np.array([kf.pose for kf in kfs])
        optimised = np.array([make_pose(p) for p in positions])
        assert ate(gt, optimised) < 0.7 * ate(gt, odom)
        assert ate(gt, optimised) == pytest.approx(_offline_ate(gt, kfs, closures), abs=0.02)
        assert io.paths[-1].header.frame_id == "map"

        def markers() -> dict[str, int]:
            return {m.ns: len(m.points) for m in io.markers[-1].markers} if io.markers else {}

        expected = {
            "odometry": 2 * (len(kfs) - 1),
            "loops": 2 * len(closures),
            "rejected_loops": 0,
            "unanchored_sessions": 0,  # one odometry session
        }
        assert spin_until(executor, lambda: markers() == expected, 10.0), markers()

        assert io.save.wait_for_service(timeout_sec=10.0)
        future = io.save.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10.0)
        assert future.result().success, future.result().message
        assert len(tum.read_text().splitlines()) == len(kfs)
    finally:
        executor.shutdown()
        node.shutdown()
        node.destroy_node()
        io.node.destroy_node()


@pytest.mark.ros
@pytest.mark.parametrize("kept", [True, False], ids=["late-joiner", "volatile"])
def test_node_receives_what_was_published_before_it_started(ros_context, spin_until, kept: bool) -> None:
    """A graph started after the detector gets its kept history; ``transient_local_inputs: false`` takes a
    VOLATILE publisher (which keeps nothing for it: only what comes after the match arrives)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from loopgnn_ros.nodes.pose_graph_node import create_node

    _, kfs, closures = _world()
    by_query = {c.query_id: c for c in closures}
    io = _Io(ros_context, "/late", kept=kept)
    early = 12
    for kf in kfs[:early]:  # nobody listens yet
        io.keyframe(kf)
        if kf.id in by_query:
            io.loop(by_query[kf.id])
    node = create_node(
        context=ros_context,
        parameter_overrides=[
            Parameter("keyframes_topic", value="/late/keyframes"),
            Parameter("loop_closures_topic", value="/late/loop_closures"),
            Parameter("transient_local_inputs", value=kept),
            Parameter("path_period_s", value=0.0),
        ],
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(io.node)
    try:
        assert spin_until(executor, io.matched, timeout_s=20.0)
        if kept:
            assert spin_until(executor, lambda: io.path_size() == early, 20.0), io.path_size()
            assert node.graph.stats.loops == sum(q < early for q in by_query)
            rest = kfs[early:]
        else:
            spin_until(executor, lambda: False, 1.0)
            assert io.path_size() == 0 and node.received["keyframes"] == 0  # VOLATILE: gone
            rest = kfs
        for kf in rest:
            io.keyframe(kf)
            if kf.id in by_query:
                io.loop(by_query[kf.id])
        assert spin_until(executor, lambda: io.path_size() == len(kfs), 20.0), io.path_size()
        assert spin_until(executor, lambda: node.graph.stats.loops == len(closures), 10.0)
        assert sum(node.skipped.values()) == 0, node.skipped
    finally:
        executor.shutdown()
        node.shutdown()
        node.destroy_node()
        io.node.destroy_node()


PG_ARGS = [
    "-m",
    "loopgnn_ros.nodes.pose_graph_node",
    "--ros-args",
    "-p",
    "keyframes_topic:=/proc/keyframes",
    "-p",
    "loop_closures_topic:=/proc/loop_closures",
]


@pytest.mark.ros
@pytest.mark.slow
def test_node_process_restarts_on_its_map(
    ros_context, ros_process, spin_until, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A separate pose_graph process with a map file: stop it, start it again, the same path comes back."""
    from loopgnn_ros.data.datasets import load_dataset_config

    gt, kfs, _ = _world()
    ext = load_dataset_config("td2").body_t_camera
    stamps = [kf.stamp_ns for kf in kfs]
    closures = loops(gt, stamps, N, metric=False, every=2, ext=ext)  # the detector's camera has a lever arm
    args = [*PG_ARGS, "-p", f"map_path:={tmp_path / 'graph.db'}"]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    first = ros_process(args, cwd=str(REPO))
    io = _Io(ros_context, "/proc")
    try:
        assert spin_until(io.node, io.matched, timeout_s=60.0), first.stderr
        by_query = {c.query_id: c for c in closures}
        for kf in kfs:
            io.keyframe(kf)
            if kf.id in by_query:
                io.loop(by_query[kf.id], ext)
        last = closures[-1].query_id

        def optimised() -> bool:
            if io.path_size() != len(kfs):
                return False
            pos = _positions(io.paths[-1])
            return ate(gt, np.array([make_pose(p) for p in pos])) < 0.7 * ate(
                gt, np.array([k.pose for k in kfs])
            )

        assert spin_until(io.node, optimised, timeout_s=60.0)
        while True:  # the worker may still be adding a last batch: wait until the path settles
            published = len(io.paths)
            spin_until(io.node, lambda: False, timeout_s=2.0)
            if len(io.paths) == published:
                break
        before = _positions(io.paths[-1])
        assert last < len(kfs)
        first.terminate()
        first.communicate(timeout=20)
        io.paths.clear()
        second = ros_process(args, cwd=str(REPO))  # the restart rebuilds the graph and publishes it (latched)
        assert spin_until(io.node, lambda: io.path_size() == len(kfs), timeout_s=60.0), second.poll()
        # the live node batched its updates as they came, the restart adds the stored graph at once:
        # iSAM2's incremental solution depends on the batching by well under a millimetre
        np.testing.assert_allclose(_positions(io.paths[-1]), before, atol=1e-3)
    finally:
        io.node.destroy_node()


def _many_loops(gt: np.ndarray, stamps: list[int], n_per_lap: int, per_query: int) -> list[LoopClosure]:
    """Return ``per_query`` scale-free loops per second-lap keyframe (its nearest first-lap views)."""
    from posegraph_synth import camera_relative_pose

    out = []
    for q in range(n_per_lap, len(gt)):
        d = np.linalg.norm(gt[:n_per_lap, :2, 3] - gt[q, :2, 3], axis=1)
        for m in np.argsort(d)[:per_query]:
            T = camera_relative_pose(gt[q], gt[int(m)], BODY_T_OPTICAL)
            T[:3, 3] /= np.linalg.norm(T[:3, 3])
            out.append(LoopClosure(q, int(m), stamps[q], stamps[int(m)], T, metric_scale=False))
    return out


@pytest.mark.ros
@pytest.mark.slow
def test_busy_node_bounds_and_reports_its_backlog_and_stops_cleanly(
    ros_context, ros_process, spin_until, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A flood of loop closures: the backlog stays within max_queued_loops (in /diagnostics and in
    ~/save_trajectory's answer), every closure is accounted for, and SIGINT mid-work exits cleanly."""
    import signal

    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger

    n_per_lap, bound = 60, 25
    gt, odom, stamps = circle_world(n_per_lap, radius=5.0, lap2_radius=5.4)
    kfs = keyframes(odom, stamps)
    closures = _many_loops(gt, stamps, n_per_lap, per_query=5)
    args = [*PG_ARGS, "-p", f"max_queued_loops:={bound}", "-p", "diagnostics_period_s:=0.1"]
    args += ["-p", f"trajectory_path:={tmp_path / 'traj.tum'}"]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    process = ros_process(args, cwd=str(REPO))
    io = _Io(ros_context, "/proc")
    status: list[dict[str, str]] = []

    def on_diagnostics(msg: Any) -> None:
        status.extend({kv.key: kv.value for kv in s.values} for s in msg.status if "pose graph" in s.name)

    io.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
    try:
        assert spin_until(io.node, io.matched, timeout_s=60.0), process.stderr
        for kf in kfs:
            io.keyframe(kf)
        for closure in closures:
            io.loop(closure)
        assert io.save.wait_for_service(timeout_sec=10.0)
        future = io.save.call_async(Trigger.Request())
        assert spin_until(io.node, future.done, 30.0)
        assert "loop closures queued" in future.result().message, future.result().message

        def settled() -> bool:
            return (
                bool(status)
                and status[-1]["received_loops"] == str(len(closures))  # delivered: not still in DDS
                and status[-1]["queued_loops"] == "0"
                and status[-1]["keyframes"] == str(len(kfs))
            )

        assert spin_until(io.node, settled, 120.0), status[-1:] or process.stderr
        last = status[-1]
        assert max(int(s["queued_loops"]) for s in status) <= bound
        assert int(last["queued_loops_peak"]) <= bound and last["max_queued_loops"] == str(bound)
        accounted = int(last["loops"]) + int(last["dropped_loops"]) + int(last["loops_pending"])
        assert accounted == len(closures), last

        for closure in closures[: len(closures) // 2]:  # busy again, then Ctrl-C
            io.loop(closure)
        spin_until(io.node, lambda: int(status[-1]["queued_loops"]) > 0, 5.0)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        io.node.destroy_node()
    assert process.returncode == 0, err
    assert "Traceback" not in out + err and "context is invalid" not in out + err, err
