"""Reduced pose graph (``reduce_graph``): revisits hang from the variables of the mapped place."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from posegraph_synth import ate, yaw_pose

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, camera_relative_pose, invert, make_pose
from loopgnn_ros.core.posegraph import PoseGraph, PoseGraphConfig
from loopgnn_ros.core.posegraph.reduction import (
    Attachment,
    GraphReduction,
    compose_covariance,
    fuse,
    merge_attachment,
)
from loopgnn_ros.core.types import Keyframe, LoopClosure

PLACES = 40
LAPS = 6
REDUCED = PoseGraphConfig(reduce_graph=True, loop_redundancy_hops=2)


def laps_world(laps: int = LAPS, places: int = PLACES) -> tuple[np.ndarray, np.ndarray]:
    """Return (gt, odom) body poses of ``laps`` laps of a 5 m circle, odd laps on a lane 0.3 m outside."""
    gt = []
    for lap in range(laps):
        r = 5.0 + 0.3 * (lap % 2)
        for i in range(places):
            a = 2 * np.pi * (i + 0.5 * (lap % 2)) / places
            gt.append(yaw_pose(r * np.sin(a), 5.0 - r * np.cos(a), a))
    gt_arr = np.array(gt)
    odom = [gt_arr[0]]
    for k in range(1, len(gt_arr)):
        d = invert(gt_arr[k - 1]) @ gt_arr[k]
        odom.append(odom[-1] @ yaw_pose(d[0, 3] * 1.04, d[1, 3] * 1.04, np.arctan2(d[1, 0], d[0, 0]) + 0.006))
    return gt_arr, np.array(odom)


def lap_loops(
    gt: np.ndarray, *, metric: bool, per_keyframe: int = 2, wrong_every: int = 0, seed: int = 0
) -> dict[int, list[LoopClosure]]:
    """Return each keyframe's loops from lap 2 on: to the nearest keyframe of random earlier laps."""
    rng = np.random.default_rng(seed)
    out: dict[int, list[LoopClosure]] = {}
    n = 0
    for q in range(PLACES, len(gt)):
        laps = rng.choice(q // PLACES, size=min(per_keyframe, q // PLACES), replace=False)
        for lap in laps:
            block = gt[lap * PLACES : (lap + 1) * PLACES, :2, 3]
            m = int(lap * PLACES + np.argmin(np.linalg.norm(block - gt[q, :2, 3], axis=1)))
            T = camera_relative_pose(gt[q], gt[m], BODY_T_OPTICAL)
            n += 1
            if wrong_every and n % wrong_every == 0:
                T = make_pose(2.0 * rng.normal(size=3), T[:3, :3])
            if not metric:  # between coinciding cameras the direction is noise: any will do
                t = T[:3, 3] if np.linalg.norm(T[:3, 3]) > 1e-6 else rng.normal(size=3)
                T[:3, 3] = t / np.linalg.norm(t)
            stamp = 1_000_000_000 + 100_000_000
            out.setdefault(q, []).append(LoopClosure(q, m, stamp * q, stamp * m, T, metric))
    return out


def drive(pg: PoseGraph, odom: np.ndarray, loops: dict[int, list[LoopClosure]]) -> PoseGraph:
    for k in range(len(odom)):
        pg.add_keyframe(Keyframe(id=k, stamp_ns=1_000_000_000 + k * 100_000_000, pose=odom[k]))
        if k in loops:
            pg.add_loops(loops[k])
    return pg


@pytest.mark.parametrize("metric", [True, False])
def test_revisits_merge_and_the_graph_stays_the_size_of_the_place(metric: bool) -> None:
    """Six laps: the reduced graph keeps about one lap of variables and the full graph's accuracy."""
    gt, odom = laps_world()
    loops = lap_loops(gt, metric=metric)
    full = drive(PoseGraph(PoseGraphConfig()), odom, loops)
    reduced = drive(PoseGraph(REDUCED), odom, loops)
    assert full.variable_count == len(gt) == len(reduced)
    assert reduced.variable_count <= PLACES + 8
    assert reduced.stats.keyframes_merged >= len(gt) - PLACES - 8
    est = reduced.estimate()
    assert sorted(est) == list(range(len(gt)))
    odometry_ate = ate(gt, odom)
    assert odometry_ate > 1.0
    assert ate(gt, est) < max(1.25 * ate(gt, full.estimate()), 0.1)


def test_wrong_loops_do_not_settle_a_keyframe() -> None:
    """Every fifth loop is wrong by metres: the estimate is as good as the full graph's on the true loops.

    The world's 4 % odometry scale drift is common to every lap, which loops between laps cannot see: the
    full graph ends 0.28 m off too. A revisit keyframe is as close to the truth as the lap it hangs on.
    """
    gt, odom = laps_world(laps=4)
    clean = drive(PoseGraph(PoseGraphConfig()), odom, lap_loops(gt, metric=True, seed=1))
    pg = drive(PoseGraph(REDUCED), odom, lap_loops(gt, metric=True, wrong_every=5, seed=1))
    assert pg.stats.keyframes_merged > 100
    assert ate(gt, pg.estimate()) < 1.1 * ate(gt, clean.estimate())
    est = pg.estimate()
    errors = np.array([np.linalg.norm(est[k][:3, 3] - gt[k][:3, 3]) for k in range(len(gt))])
    assert errors[PLACES:].max() < errors[:PLACES].max() + 0.05


def test_exploration_without_loops_equals_the_full_graph() -> None:
    """No loops: every keyframe becomes a variable on its odometry factor, as in the full graph."""
    _, odom = laps_world(laps=1)
    full = drive(PoseGraph(PoseGraphConfig()), odom, {})
    reduced = drive(PoseGraph(REDUCED), odom, {})
    reduced.settle()
    assert reduced.variable_count == len(odom)
    a, b = full.estimate(), reduced.estimate()
    for k in a:
        np.testing.assert_allclose(b[k], a[k], atol=1e-6)


def test_restart_rebuilds_the_reduced_graph(tmp_path: Path) -> None:
    gt, odom = laps_world(laps=3)
    loops = lap_loops(gt, metric=False, seed=2)
    path = tmp_path / "graph.db"
    live = drive(PoseGraph.open(path, REDUCED), odom, loops)
    before, count = live.estimate(), live.variable_count
    live.close()
    with PoseGraph.open(path, REDUCED) as again:
        assert again.variable_count == count and len(again) == len(gt)
        after = again.estimate()
    for k in before:
        np.testing.assert_allclose(after[k], before[k], atol=1e-6)


def test_a_keyframe_of_a_new_session_is_a_variable_and_loops_join_it() -> None:
    """An odometry reset mid-run: the new session's first keyframe gets its own loose prior."""
    gt, odom = laps_world(laps=3)
    jump = make_pose([40.0, -7.0, 0.0], np.eye(3))
    reset = 2 * PLACES + 5
    pg = PoseGraph(REDUCED)
    loops = lap_loops(gt, metric=True, seed=3)
    for k in range(len(odom)):
        pose = odom[k] if k < reset else jump @ odom[k]
        pg.add_keyframe(Keyframe(id=k, stamp_ns=k * 100_000_000 + 1, pose=pose, session=int(k >= reset)))
        pg.add_loops(loops.get(k, []))
    assert pg.unanchored_sessions() == []
    assert not pg.estimate().keys() - set(range(len(gt)))
    without = drive(PoseGraph(REDUCED), odom, loops)
    assert ate(gt, pg.estimate()) < 1.2 * ate(gt, without.estimate())


def test_covariance_propagation_matches_sampling() -> None:
    """``compose_covariance`` and ``merge_attachment`` against Monte Carlo, to first order (right tangent)."""
    rng = np.random.default_rng(0)
    T_a, T_b = make_pose([1.0, 0.5, 0.2], yaw_pose(0, 0, 0.7)[:3, :3]), make_pose([2.0, -1.0, 0.1], np.eye(3))
    cov_a = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 5e-4])
    cov_b = np.diag([3e-4, 1e-4, 2e-4, 4e-4, 1e-3, 2e-3])

    def sample(T: np.ndarray, cov: np.ndarray) -> np.ndarray:
        return T @ gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), cov)).matrix()

    def spread(samples: list[np.ndarray], mean: np.ndarray) -> np.ndarray:
        xs = np.array([gtsam.Pose3.Logmap(gtsam.Pose3(invert(mean) @ s)) for s in samples])
        return np.cov(xs.T)

    composed = [sample(T_a, cov_a) @ sample(T_b, cov_b) for _ in range(20000)]
    np.testing.assert_allclose(
        spread(composed, T_a @ T_b), compose_covariance(cov_a, T_b, cov_b), rtol=0.1, atol=5e-5
    )
    match = Attachment(3, T_a, cov_a)
    merged = merge_attachment(match, T_b, cov_b)
    np.testing.assert_allclose(merged.offset, T_a @ invert(T_b), atol=1e-12)
    samples = [sample(T_a, cov_a) @ invert(sample(T_b, cov_b)) for _ in range(20000)]
    np.testing.assert_allclose(spread(samples, merged.offset), merged.covariance, rtol=0.1, atol=5e-5)


def test_a_loop_between_attached_keyframes_is_put_on_their_anchors() -> None:
    """``between`` is exact: the anchors' relative pose that puts both keyframes where the loop says."""
    red = GraphReduction()
    T_ak = make_pose([0.3, 0.1, 0.0], yaw_pose(0, 0, 0.2)[:3, :3])
    T_bm = make_pose([0.0, 0.4, 0.1], np.eye(3))
    red.extend(0, 5, T_ak, np.eye(6) * 1e-4)
    red.merge(5, Attachment(0, T_ak, np.eye(6) * 1e-4))
    red.extend(1, 9, T_bm, np.eye(6) * 1e-4)
    loop = make_pose([1.0, -0.5, 0.2], yaw_pose(0, 0, -0.4)[:3, :3])
    a, b, T_ab, cov = red.between(5, 9, loop, np.eye(6) * 1e-3)
    assert (a, b) == (0, 1)
    X_a = make_pose([2.0, 1.0, 0.0], yaw_pose(0, 0, 1.0)[:3, :3])
    X_b = X_a @ T_ab
    np.testing.assert_allclose(invert(X_a @ T_ak) @ (X_b @ T_bm), loop, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_fusing_two_estimates_weighs_them_by_their_information() -> None:
    """Known answer: equal covariances meet halfway and keep their certainty; a far tighter estimate wins."""
    cov = np.eye(6) * 1e-2
    first = Attachment(2, make_pose([1.0, 0.0, 0.0], np.eye(3)), cov)
    other = make_pose([1.2, 0.4, 0.0], np.eye(3))
    half = fuse(first, other, cov)
    np.testing.assert_allclose(half.offset[:3, 3], [1.1, 0.2, 0.0], atol=1e-9)
    np.testing.assert_allclose(half.covariance, cov, atol=1e-9)
    tight = fuse(first, other, cov * 1e-6)
    np.testing.assert_allclose(tight.offset, other, atol=1e-5)
    assert tight.anchor == 2


def test_a_reduced_file_reopened_as_a_full_graph_gets_every_loop(tmp_path: Path) -> None:
    """The loops a reduced run left out are not left out by a graph that leaves nothing out."""
    gt, odom = laps_world(laps=3)
    loops = lap_loops(gt, metric=True, seed=4)
    path = tmp_path / "graph.db"
    with drive(PoseGraph.open(path, REDUCED), odom, loops) as reduced:
        assert reduced.stats.loops_redundant > 0
    total = sum(len(v) for v in loops.values())
    with PoseGraph.open(path, PoseGraphConfig()) as full:
        assert full.stats.loops == total and full.stats.loops_redundant == 0
        assert full.variable_count == len(gt)
        full_ate = ate(gt, full.estimate())
    with PoseGraph.open(path, REDUCED) as again:  # and back: the reduced decisions are made afresh
        assert again.variable_count < len(gt) / 2
        assert ate(gt, again.estimate()) < 1.25 * full_ate
