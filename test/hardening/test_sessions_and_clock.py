"""Over DDS: an odometry reset mid-run becomes a session that later loops join; a /clock jumping back.

Both nodes run in this process on one executor with the test's publisher node. The ATE of a run with a reset
against one without is checked on the pose graph itself (test/core/test_sessions.py): the panorama views
used here rotate about one point, so their loop translations say little about positions.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_io import DetectorIo, circle_pose, detector_params, fit_vocabulary, lap_column, panorama, view

import msg_adapters as ma
from loopgnn_ros.core.geometry import make_pose

STEPS = 16
T0, DT = 4_000_000_000_000, 200_000_000
pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope="module")
def pano() -> np.ndarray:
    return panorama(seed=11)


@pytest.fixture(scope="module")
def vocabulary(tmp_path_factory: pytest.TempPathFactory, pano: np.ndarray) -> Path:
    return fit_vocabulary(tmp_path_factory.mktemp("vocab") / "vlad_xfeat.npz", pano)


class _Rig:
    """The detector (and optionally the pose graph) with the test's I/O node on one executor."""

    def __init__(self, context: Any, spin_until: Callable[..., bool], detector_params: list[Any]) -> None:
        from rclpy.executors import SingleThreadedExecutor

        from loopgnn_ros.nodes.detector_node import create_node

        self.detector = create_node(context=context, parameter_overrides=detector_params)
        self.io = DetectorIo(context)
        self.nodes: list[Any] = [self.detector, self.io.node]
        self.executor = SingleThreadedExecutor(context=context)
        self.spin_until = spin_until
        for node in self.nodes:
            self.executor.add_node(node)

    def add(self, node: Any) -> Any:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        return bool(self.spin_until(self.executor, predicate, timeout_s))

    def pause(self, seconds: float) -> None:
        self.spin_until(self.executor, lambda: False, seconds)

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            if hasattr(node, "shutdown"):
                node.shutdown()
            node.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def rig_factory(ros_context: Any, spin_until: Any) -> Iterator[Callable[[list[Any]], _Rig]]:
    rigs: list[_Rig] = []

    def make(params: list[Any]) -> _Rig:
        rigs.append(_Rig(ros_context, spin_until, params))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def test_an_odometry_reset_is_a_new_session_that_loops_join(
    ros_context: Any, rig_factory: Any, pano: np.ndarray, vocabulary: Path
) -> None:
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import MarkerArray

    from loopgnn_ros.nodes.pose_graph_node import PoseGraphNode

    rig = rig_factory(detector_params(vocabulary, None))
    graph = rig.add(
        PoseGraphNode(
            context=ros_context,
            parameter_overrides=[
                Parameter("publish_tf", value=False),
                Parameter("diagnostics_period_s", value=0.2),
            ],
        )
    )
    markers: list[Any] = []
    rig.io.node.create_subscription(MarkerArray, "/pose_graph/graph_markers", markers.append, 10)
    jump = make_pose([40.0, -25.0, 0.0], [0.0, 0.0, np.sin(1.0), np.cos(1.0)])  # the front-end re-initialised
    reset_at = 8
    assert rig.wait(
        lambda: rig.io.connected() and rig.detector.pub_keyframes.get_subscription_count() >= 2, 20.0
    )
    rig.io.camera_info(T0 - DT)
    assert rig.wait(lambda: rig.detector._raw_intrinsics is not None, 10.0)

    def drive(first: int, last: int) -> None:
        for k in range(first, last):
            step = k + 0.5 * (k // STEPS)
            pose = circle_pose(step, STEPS, 1.6)
            rig.io.frame(
                T0 + k * DT, jump @ pose if k >= reset_at else pose, view(pano, lap_column(step, STEPS))
            )
            rig.pause(0.25)

    drive(0, STEPS)  # lap 1, with the reset half-way
    assert rig.wait(lambda: len(rig.io.keyframes) >= STEPS, 90.0), len(rig.io.keyframes)
    assert rig.wait(lambda: len(graph.graph) >= STEPS, 30.0)
    sessions = {int(k.id): int(k.session) for k in rig.io.keyframes}
    assert [sessions[i] for i in range(STEPS)] == [0] * reset_at + [1] * (STEPS - reset_at)
    assert rig.detector.diagnostics_values()["session"] == "1"
    assert graph.graph.sessions.session_of(reset_at) == 1
    assert (reset_at - 1, reset_at) not in graph.graph.odometry_edges()  # no factor across the jump
    if not graph.graph.unanchored_sessions():  # a loop inside lap 1 may already join the sessions
        pytest.skip("lap 1 closed a loop across the reset by itself")

    def unanchored_drawn() -> bool:
        return bool(markers) and any(m.ns == "unanchored_sessions" and m.points for m in markers[-1].markers)

    assert rig.wait(unanchored_drawn, 10.0)
    assert graph.diagnostics_values()["sessions_unanchored"] == "1"

    drive(STEPS, STEPS + STEPS // 2 + 2)  # lap 2 (session 1) revisits session 0's part of lap 1
    first_lap = set(range(reset_at))
    assert rig.wait(
        lambda: (
            any(int(c.match_id) in first_lap for c in rig.io.closures)
            and not graph.graph.unanchored_sessions()
        ),
        120.0,
    ), [(c.query_id, c.match_id) for c in rig.io.closures]
    values = graph.diagnostics_values()
    assert values["sessions"] == "2" and values["sessions_unanchored"] == "0"


def test_a_clock_jumping_back_resets_pairing_and_the_map_carries_on(
    ros_context: Any, rig_factory: Any, pano: np.ndarray, vocabulary: Path, tmp_path: Path
) -> None:
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from loopgnn_ros.core.store import MapStore

    map_path = tmp_path / "map.db"
    params = [*detector_params(vocabulary, map_path), Parameter("use_sim_time", value=True)]
    rig = rig_factory(params)
    clock = rig.io.node.create_publisher(
        Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
    )
    n = 10

    def tick(stamp: int) -> None:
        msg = Clock()
        msg.clock = ma.ns_to_stamp(stamp)
        clock.publish(msg)

    assert rig.wait(lambda: rig.io.connected() and clock.get_subscription_count() > 0, 20.0)
    tick(T0 - DT)
    rig.io.camera_info(T0 - DT)
    assert rig.wait(lambda: rig.detector._raw_intrinsics is not None, 10.0)

    def play(duplicate_at: int | None = None) -> None:
        for k in range(n):
            tick(T0 + k * DT)
            pose = circle_pose(k, STEPS, 1.6)
            rig.io.frame(T0 + k * DT, pose, view(pano, lap_column(k, STEPS)))
            if k == duplicate_at:  # the same stamp again: the out-of-order rule skips it
                rig.pause(0.1)
                rig.io.frame(T0 + k * DT, pose, view(pano, lap_column(k, STEPS)))
            rig.pause(0.25)

    play()
    assert rig.wait(lambda: len(rig.io.keyframes) >= n, 90.0), len(rig.io.keyframes)
    skipped_before = rig.detector.skipped["out-of-order image stamp"]
    tick(T0 - DT)  # the bag starts over: /clock jumps back
    assert rig.wait(lambda: rig.detector.clock_jumps_back == 1, 10.0)
    rig.pause(0.3)
    play(duplicate_at=4)
    assert rig.wait(lambda: len(rig.io.keyframes) >= 2 * n, 90.0), len(rig.io.keyframes)
    assert rig.wait(lambda: rig.io.diag("clock_jumps_back") == 1, 10.0)
    assert rig.detector.skipped["out-of-order image stamp"] == skipped_before + 1
    keyframes = [(int(k.id), ma.header_stamp_ns(k), int(k.session)) for k in rig.io.keyframes]
    assert [i for i, _, _ in keyframes] == list(range(2 * n))  # unique ids, in order
    assert [s for _, s, _ in keyframes[n:]] == [s for _, s, _ in keyframes[:n]]  # the same stamps again
    assert {s for _, _, s in keyframes[n:]} == {1}
    replayed = {c.match_id for c in rig.io.closures if c.query_id >= n}
    assert replayed & set(range(n)), "the second play closes no loop with the first"
    rig.detector.shutdown()
    rig.nodes.remove(rig.detector)
    rig.executor.remove_node(rig.detector)
    rig.detector.destroy_node()
    with MapStore(map_path) as store:  # integrity-checked on open; both plays, ids unique
        assert [(kf.id, kf.stamp_ns, kf.session) for kf in store.keyframes()] == keyframes


def test_the_pose_graph_notices_a_reset_the_detector_did_not_report(
    ros_context: Any, spin_until: Any
) -> None:
    import rclpy
    from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from loopgnn_ros.core.types import Keyframe
    from loopgnn_ros.nodes.pose_graph_node import PoseGraphNode

    node = PoseGraphNode(context=ros_context, parameter_overrides=[Parameter("publish_tf", value=False)])
    io = rclpy.create_node("session_io", context=ros_context)
    kept = QoSProfile(  # the detector's outputs: reliable, transient local
        depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    pub = io.create_publisher(KeyframeMsg, "/detector/keyframes", kept)
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (node, io):
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 20.0)
        for k in range(12):  # 1 m/s, then the odometry jumps 100 m in 0.5 s (session field stays 0)
            pose = make_pose([0.5 * k + (100.0 if k >= 8 else 0.0), 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            pub.publish(ma.keyframe_to_msg(Keyframe(k, T0 + k * 500_000_000, pose), "odom", "base_link"))
        assert spin_until(executor, lambda: len(node.graph) == 12, 20.0)
        assert node.graph.sessions.session_of(7) == 0 and node.graph.sessions.session_of(8) == 1
        assert (7, 8) not in node.graph.odometry_edges()
        values = node.diagnostics_values()
        assert values["sessions"] == "2" and values["sessions_unanchored"] == "1"
    finally:
        for n in (node, io):
            executor.remove_node(n)
        node.shutdown()
        node.destroy_node()
        io.destroy_node()
        executor.shutdown()
