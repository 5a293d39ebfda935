"""Odometry sessions: the reset rule, and a pose graph whose odometry resets mid-run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from posegraph_synth import ate, circle_world, keyframes, loops, yaw_pose

from loopgnn_ros.core.posegraph import PoseGraph, PoseGraphConfig
from loopgnn_ros.core.sessions import SessionConfig, SessionTracker

S = 1_000_000_000


def test_steady_motion_stays_in_one_session() -> None:
    tracker = SessionTracker()
    for k in range(200):  # 10 m/s, turning 90 deg/s, at 20 Hz, with a covariance that grows
        cov = np.eye(6) * (0.01 + 0.001 * k)
        assert not tracker.observe(k * S // 20, yaw_pose(0.5 * k, 0.0, np.radians(4.5 * k)), cov, "odom>imu")
    assert tracker.session == 0


@pytest.mark.parametrize(
    ("pose", "cov", "frames", "reason"),
    [
        (yaw_pose(12.0, 0.0, 0.0), None, "odom>imu", "jump of"),  # 10 m in 0.1 s
        (yaw_pose(2.1, 0.0, np.radians(170.0)), None, "odom>imu", "turn of"),  # 170 deg in 0.1 s
        (yaw_pose(2.1, 0.0, 0.0), np.eye(6) * 1e-6, "odom>imu", "variance fell"),  # re-initialised
        (yaw_pose(2.1, 0.0, 0.0), None, "global>imu", "frames changed"),  # a new frame
    ],
)
def test_each_kind_of_reset_starts_a_new_session(
    pose: np.ndarray, cov: np.ndarray | None, frames: str, reason: str
) -> None:
    tracker = SessionTracker()
    assert not tracker.observe(0, yaw_pose(0.0, 0.0, 0.0), np.eye(6) * 0.5, "odom>imu")
    assert not tracker.observe(S, yaw_pose(2.0, 0.0, 0.0), np.eye(6) * 0.5, "odom>imu")
    assert tracker.observe(S + S // 10, pose, np.eye(6) * 0.5 if cov is None else cov, frames)
    assert tracker.session == 1 and reason in tracker.last_reason
    assert not tracker.observe(S + S // 5, pose, np.eye(6) * 0.5 if cov is None else cov, frames)


def test_close_stamps_and_disabled_rules_do_not_reset() -> None:
    tracker = SessionTracker(SessionConfig(min_interval_s=0.05))
    tracker.observe(0, yaw_pose(0.0, 0.0, 0.0))
    assert not tracker.observe(1000, yaw_pose(0.5, 0.0, 0.0))  # 0.5 m in 1 us: jitter, over 0.05 s = 10 m/s
    off = SessionTracker(SessionConfig(max_speed_mps=0.0, max_turn_rate_dps=0.0, covariance_drop=0.0))
    off.observe(0, yaw_pose(0.0, 0.0, 0.0), np.eye(6))
    assert not off.observe(S, yaw_pose(1e4, 0.0, 3.0), np.eye(6) * 1e-9)
    off.force("clock jumped back")
    assert off.observe(2 * S, yaw_pose(1e4, 0.0, 3.0)) and off.last_reason == "clock jumped back"


def _reset_run(
    n: int = 40, reset_at: int = 20, path: Path | None = None
) -> tuple[float, float, PoseGraph, PoseGraph]:
    """Return (ATE without, ATE with a reset at ``reset_at``) and both graphs, on two laps with loops."""
    gt, odom, stamps = circle_world(n, radius=3.0, lap2_radius=3.4)
    closures = loops(gt, stamps, n, metric=False, every=2)
    jump = yaw_pose(-7.0, 4.0, 2.0)  # the front-end restarts in a new, unrelated frame
    to_new_frame = jump @ np.linalg.inv(odom[reset_at])
    reset = [
        replace(kf, pose=to_new_frame @ kf.pose, session=1) if kf.id >= reset_at else kf
        for kf in keyframes(odom, stamps)
    ]
    results = []
    graphs = []
    for kfs, where in ((keyframes(odom, stamps), None), (reset, path)):
        graph = PoseGraph.open(where or "", PoseGraphConfig())
        by_query = {c.query_id: c for c in closures}
        for kf in kfs:
            graph.add_keyframe(kf)
            if kf.id in by_query:
                graph.add_loop(by_query[kf.id])
        results.append(ate(gt, graph.estimate()))
        graphs.append(graph)
    return results[0], results[1], graphs[0], graphs[1]


def test_a_reset_mid_run_becomes_a_session_that_loops_join(tmp_path: Path) -> None:
    plain, with_reset, _, graph = _reset_run(path=tmp_path / "graph.db")
    assert (19, 20) not in graph.odometry_edges()  # no factor across the jump
    assert len(graph.odometry_edges()) == len(graph) - 2
    assert graph.sessions.sessions == [0, 1]
    assert graph.unanchored_sessions() == []  # lap-2 loops into session 0 joined the chains
    assert with_reset <= 1.2 * plain, (plain, with_reset)
    before = graph.estimate()
    graph.close()
    with PoseGraph.open(tmp_path / "graph.db") as again:  # the session survives a restart
        assert again.sessions.session_of(20) == 1 and again.sessions.session_of(19) == 0
        for kid, pose in before.items():
            np.testing.assert_allclose(again.estimate()[kid], pose, atol=1e-6)


def test_a_new_session_without_loops_is_loosely_anchored_where_the_last_one_ended() -> None:
    _, odom, stamps = circle_world(20, radius=3.0)
    graph = PoseGraph(PoseGraphConfig())
    jump = yaw_pose(50.0, -20.0, 1.0)
    for kf in keyframes(odom, stamps)[:15]:
        moved = kf.id >= 10
        graph.add_keyframe(replace(kf, pose=jump @ kf.pose, session=1) if moved else kf)
    assert graph.unanchored_sessions() == [1]
    est = graph.estimate()
    # the chain's first keyframe sits at the previous keyframe's estimate, not 50 m away
    assert np.linalg.norm(est[10][:3, 3] - est[9][:3, 3]) < 1e-3
    np.testing.assert_allclose(  # inside the session the odometry holds
        np.linalg.inv(est[10]) @ est[14], np.linalg.inv(odom[10]) @ odom[14], atol=1e-4
    )
