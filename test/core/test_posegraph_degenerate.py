"""Degenerate loops and failed iSAM2 updates (issue 17): revisits at the same pose, rollback, restart."""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import pytest
from posegraph_synth import arbitrary_direction_loops, ate, circle_world, keyframes, loops, revisit_world

from loopgnn_ros.core.geometry import camera_relative_pose, make_pose, relative_pose
from loopgnn_ros.core.posegraph import LoopOutcome, PoseGraph, PoseGraphConfig, admission, isam
from loopgnn_ros.core.types import Keyframe, LoopClosure

N = 30  # keyframes per lap of the revisit world
STAMPS = [1_000_000_000 + k * 100_000_000 for k in range(2 * N)]


def run(pg: PoseGraph, kfs: list[Keyframe], closures: list[LoopClosure]) -> PoseGraph:
    """Feed keyframes in order, each loop right after its query keyframe; no call may raise."""
    by_query: dict[int, list[LoopClosure]] = {}
    for c in closures:
        by_query.setdefault(c.query_id, []).append(c)
    for kf in kfs:
        assert pg.add_keyframe(kf)
        for c in by_query.get(kf.id, []):
            assert pg.add_loop(c) is LoopOutcome.ADDED
    return pg


def revisit(aside: float) -> tuple[np.ndarray, list[Keyframe], list[LoopClosure]]:
    poses = revisit_world(N, aside)
    return poses, keyframes(poses, STAMPS), arbitrary_direction_loops(poses, N)


class FailingISAM2:
    """An iSAM2 whose next ``update`` raises as gtsam's does; everything else is the real one's."""

    def __init__(self, real: Any) -> None:
        self.real, self.armed = real, True

    def update(self, *args: Any) -> Any:
        if self.armed:
            self.armed = False
            raise RuntimeError(
                "\nIndeterminate linear system detected while working near variable (injected)"
            )
        return self.real.update(*args)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.real, name)


def edges(pg: PoseGraph) -> list[tuple[int, int, bool, bool, bool, bool]]:
    return [
        (e.closure.query_id, e.closure.match_id, e.metric, e.active, e.rotation_only, e.failed)
        for e in pg.loop_edges()
    ]


def assert_same_poses(a: dict[int, np.ndarray], b: dict[int, np.ndarray], atol: float) -> None:
    assert sorted(a) == sorted(b)
    for k, pose in a.items():
        np.testing.assert_allclose(pose, b[k], atol=atol, err_msg=f"keyframe {k}")


@pytest.mark.parametrize("aside", [0.0, 1e-4, 1e-2])
def test_revisit_at_the_same_pose_closes_as_rotation_only(aside: float) -> None:
    """Two laps with identical odometry (lap 2 ``aside`` m to the left), loops with arbitrary directions."""
    poses, kfs, closures = revisit(aside)
    pg = run(PoseGraph(), kfs, closures)
    assert len(pg) == 2 * N and pg.stats.loops == len(closures) == 10
    assert pg.stats.loops_rotation_only == 10 and pg.stats.loops_failed == pg.stats.isam_failures == 0
    assert all(e.rotation_only and e.active and not e.failed for e in pg.loop_edges())
    est = pg.estimate()
    for k in range(N):  # lap 2 is lap 1, aside
        np.testing.assert_allclose(est[N + k], est[k] @ make_pose([0.0, aside, 0.0]), atol=1e-6)
    assert ate(poses, est) < 1e-6  # and both are the (exact) odometry


def test_rotation_only_loop_known_answer() -> None:
    """Two keyframes at one place: odometry says no turn (sigma 0.01 rad), the loop 0.01 rad (sigma 0.02)."""
    pg = PoseGraph(PoseGraphConfig(outlier_guard="none"))
    pg.add_keyframe(Keyframe(id=0, stamp_ns=0))
    pg.add_keyframe(Keyframe(id=1, stamp_ns=1))
    ext = pg.body_t_camera
    yaw = 0.01
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    T = camera_relative_pose(np.eye(4), make_pose([0.0, 0.0, 0.0], turn), ext)
    T[:3, 3] = [0.6, 0.0, 0.8]  # any direction
    pg.add_loop(LoopClosure(query_id=0, match_id=1, query_stamp_ns=0, match_stamp_ns=1, T_query_match=T))
    assert pg.loop_edges()[0].rotation_only
    rel = relative_pose(*(pg.estimate()[k] for k in (0, 1)))
    # information-weighted: 0.01 * 0.02**-2 / (0.01**-2 + 0.02**-2) = 0.002 rad, no translation
    assert np.arctan2(rel[1, 0], rel[0, 0]) == pytest.approx(0.002, abs=1e-7)
    np.testing.assert_allclose(rel[:3, 3], 0.0, atol=1e-7)


def test_revisit_aside_keeps_its_direction() -> None:
    """A lane 0.3 m aside, true directions: the loops keep them (essential matrix); the answer stays put."""
    poses = revisit_world(N, 0.3)
    closures = []
    for c in arbitrary_direction_loops(poses, N):
        T = camera_relative_pose(poses[c.query_id], poses[c.match_id])
        T[:3, 3] /= np.linalg.norm(T[:3, 3])
        closures.append(dataclasses.replace(c, T_query_match=T))
    pg = run(PoseGraph(PoseGraphConfig(scale_from_triangulation=False)), keyframes(poses, STAMPS), closures)
    assert pg.stats.loops == 10 and pg.stats.loops_rotation_only == 0 and pg.stats.loops_metric == 0
    assert ate(poses, pg.estimate()) < 1e-5


def test_a_really_indeterminate_loop_is_rolled_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the rotation-only form gtsam really fails; each failed loop is left out and the graph goes on.

    Before the fix the first such loop left its factor inside iSAM2 and every later keyframe raised too.
    """
    monkeypatch.setattr(admission, "MIN_DIRECTION_BASELINE", 0.0)
    poses, kfs, closures = revisit(0.0)
    pg = run(PoseGraph(), kfs, closures)
    assert len(pg) == 2 * N and pg.stats.loops == 10
    assert pg.stats.loops_failed == pg.stats.isam_failures == 10 and pg.stats.loops_rotation_only == 0
    assert all(e.failed and not e.active for e in pg.loop_edges()) and pg.stats.loops_rejected == 0
    assert ate(poses, pg.estimate()) < 1e-6  # the odometry alone, which is exact
    # later measurements enter normally, and a failed pair is not tried again
    nxt = Keyframe(id=2 * N, stamp_ns=STAMPS[-1] + 100_000_000, pose=poses[-1] @ make_pose([0.5, 0, 0]))
    assert pg.add_keyframe(nxt)
    metric = LoopClosure(
        query_id=2 * N,
        match_id=0,
        query_stamp_ns=nxt.stamp_ns,
        match_stamp_ns=STAMPS[0],
        T_query_match=camera_relative_pose(nxt.pose, poses[0]),
        metric_scale=True,
    )
    assert pg.add_loop(metric) is LoopOutcome.ADDED and pg.loop_edges()[-1].active
    assert pg.add_loop(closures[0]) is LoopOutcome.DUPLICATE


def drifting() -> tuple[np.ndarray, list[Keyframe], list[LoopClosure]]:
    gt, odom, stamps = circle_world(40, radius=4.0, lap2_radius=4.4)
    return gt, keyframes(odom, stamps), loops(gt, stamps, 40, metric=True, every=4)


@pytest.mark.parametrize("on", ["loop", "keyframe"])
def test_a_failed_update_is_rolled_back_and_later_ones_go_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, on: str
) -> None:
    """An iSAM2 update raises once: on a loop, that loop is left out for good; on a keyframe, it stays in."""
    gt, kfs, closures = drifting()
    bad = closures[3]
    fail_before = ("loop", bad.query_id) if on == "loop" else ("keyframe", bad.query_id + 1)
    path = tmp_path / "graph.db"
    with PoseGraph.open(path) as pg:
        for kf in kfs:
            if fail_before == ("keyframe", kf.id):
                monkeypatch.setattr(pg._solver, "isam", FailingISAM2(pg._solver.isam))
            assert pg.add_keyframe(kf)
            for c in (c for c in closures if c.query_id == kf.id):
                if fail_before == ("loop", kf.id):
                    monkeypatch.setattr(pg._solver, "isam", FailingISAM2(pg._solver.isam))
                assert pg.add_loop(c) is LoopOutcome.ADDED
        assert len(pg) == len(kfs) and pg.stats.isam_failures == 1 and pg.stats.loops == len(closures)
        failed = [(e.closure.query_id, e.closure.match_id) for e in pg.loop_edges() if e.failed]
        before = pg.estimate()
    assert failed == ([(bad.query_id, bad.match_id)] if on == "loop" else [])
    reference = run(PoseGraph(), kfs, [c for c in closures if (c.query_id, c.match_id) not in failed])
    assert ate(gt, before) < 0.4 * ate(gt, np.array([kf.pose for kf in kfs]))
    assert_same_poses(before, reference.estimate(), atol=1e-3)  # a batch rebuild, then incremental again
    with PoseGraph.open(path) as again:  # the restart leaves the failed loop out as well
        assert [(e.closure.query_id, e.closure.match_id) for e in again.loop_edges() if e.failed] == failed
        assert again.stats.loops_failed == len(failed) and again.stats.isam_failures == 0
        assert_same_poses(again.estimate(), reference.estimate(), atol=1e-9)


def test_a_loop_that_goes_bad_later_is_found_and_left_out(monkeypatch: pytest.MonkeyPatch) -> None:
    """A loop inside makes every update raise, a rebuild with it too: the loops go back one at a time."""
    _, kfs, closures = drifting()
    poison = closures[2]
    poison_keys = sorted(gtsam.symbol("x", k) for k in (poison.query_id, poison.match_id))
    state = {"bad": False}
    real_new_isam = isam.new_isam

    class PoisonedISAM2(FailingISAM2):
        """Raises on any update once ``state["bad"]`` while the poison loop's factor is inside."""

        def __init__(self, real: Any) -> None:
            super().__init__(real)
            self.armed, self.inside = False, False

        def update(self, *args: Any) -> Any:
            if args:
                factors = [args[0].at(i) for i in range(args[0].size())]
                self.inside |= any(sorted(f.keys()) == poison_keys for f in factors)
            if state["bad"] and self.inside:
                raise RuntimeError("Indeterminate linear system detected (injected)")
            return self.real.update(*args)

    monkeypatch.setattr(isam, "new_isam", lambda cfg: PoisonedISAM2(real_new_isam(cfg)))
    pg = PoseGraph()
    turn = closures[6].query_id
    for kf in kfs:
        state["bad"] = kf.id >= turn
        assert pg.add_keyframe(kf)
        for c in (c for c in closures if c.query_id == kf.id):
            assert pg.add_loop(c) is LoopOutcome.ADDED
    failed = [(e.closure.query_id, e.closure.match_id) for e in pg.loop_edges() if e.failed]
    assert failed == [(poison.query_id, poison.match_id)]
    assert pg.stats.isam_failures == 1 and pg.stats.loops_failed == 1 and len(pg) == len(kfs)
    assert sum(e.active for e in pg.loop_edges()) == len(closures) - 1
    monkeypatch.setattr(isam, "new_isam", real_new_isam)
    reference = run(PoseGraph(), kfs, [c for c in closures if c is not poison])
    assert_same_poses(pg.estimate(), reference.estimate(), atol=1e-3)


def test_restart_repeats_the_rotation_only_form(tmp_path: Path) -> None:
    """The store keeps each loop's form: a restart rebuilds the same graph, also from a file without forms."""
    _, kfs, closures = revisit(1e-4)
    path = tmp_path / "graph.db"
    with PoseGraph.open(path) as pg:
        run(pg, kfs, closures)
        before, loop_edges = pg.estimate(), edges(pg)
    with sqlite3.connect(path) as conn:
        forms = conn.execute("SELECT form, COUNT(*) FROM loop_forms GROUP BY form").fetchall()
    conn.close()
    assert forms == [("rotation_only", 10)]
    with PoseGraph.open(path) as again:
        assert edges(again) == loop_edges and again.stats.loops_rotation_only == 10
        assert_same_poses(again.estimate(), before, atol=1e-9)
    with sqlite3.connect(path) as conn:  # a file from before the forms: decided afresh, and stored
        conn.execute("DROP TABLE loop_forms")
    conn.close()
    with PoseGraph.open(path) as old:
        assert edges(old) == loop_edges
        assert_same_poses(old.estimate(), before, atol=1e-9)
    with PoseGraph.open(path) as again, sqlite3.connect(path) as conn:
        assert conn.execute("SELECT COUNT(*) FROM loop_forms").fetchone() == (10,)
        assert again.stats.loops_rotation_only == 10
    conn.close()
