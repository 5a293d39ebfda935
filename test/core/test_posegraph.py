"""Known-answer tests of the gtsam pose graph: drifting circle, loops metric and scale-free, outliers."""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from posegraph_synth import ate, circle_world, keyframes, loops, yaw_pose

from loopgnn_ros.core.geometry import camera_relative_pose, invert, make_pose, quaternion_to_matrix
from loopgnn_ros.core.posegraph import (
    InvalidInputError,
    LoopOutcome,
    PoseGraph,
    PoseGraphConfig,
    PoseGraphStoreError,
    triangulate_loop_scale,
    write_tum,
)
from loopgnn_ros.core.types import Keyframe, LoopClosure
from loopgnn_ros.data.datasets import load_dataset_config

N = 60


@pytest.fixture(scope="module")
def world() -> tuple[np.ndarray, np.ndarray, list[int]]:
    return circle_world(N)


def run(graph: PoseGraph, kfs: list[Keyframe], closures: list[LoopClosure]) -> PoseGraph:
    """Feed keyframes in order, each loop right after its query keyframe (as the detector does)."""
    by_query: dict[int, list[LoopClosure]] = {}
    for c in closures:
        by_query.setdefault(c.query_id, []).append(c)
    for kf in kfs:
        graph.add_keyframe(kf)
        for c in by_query.get(kf.id, []):
            assert graph.add_loop(c) is LoopOutcome.ADDED
    return graph


def yaw_only_odometry(gt: np.ndarray) -> np.ndarray:
    odom = [gt[0]]
    for k in range(1, len(gt)):
        d = invert(gt[k - 1]) @ gt[k]
        odom.append(odom[-1] @ yaw_pose(d[0, 3], d[1, 3], np.arctan2(d[1, 0], d[0, 0]) + 0.006))
    return np.array(odom)


def false_loop(closures: list[LoopClosure], *, metric: bool) -> LoopClosure:
    """A confident loop between keyframes on opposite sides of the circle (about 10 m apart)."""
    good = closures[10]
    t = [0.3, 0.0, 0.5] if metric else [0.3, 0.0, 1.0]
    return dataclasses.replace(good, match_id=good.query_id - N - 30, T_query_match=make_pose(t))


@pytest.mark.parametrize("metric", [True, False])
def test_loops_reduce_drift(world, metric: bool) -> None:
    gt, odom, stamps = world
    graph = run(PoseGraph(PoseGraphConfig()), keyframes(odom, stamps), loops(gt, stamps, N, metric=metric))
    odom_ate, opt_ate = ate(gt, odom), ate(gt, graph.estimate())
    assert odom_ate > 2.0  # the synthetic drift is real
    assert opt_ate < 0.25 * odom_ate
    assert graph.stats.loops == 20 and graph.stats.loops_rejected == 0
    # the prior holds the first keyframe at its odometry pose
    np.testing.assert_allclose(graph.estimate()[0], odom[0], atol=1e-6)


def test_isam2_matches_batch_optimum(world) -> None:
    """The incremental solution equals a batch Levenberg-Marquardt solve of the same factors."""
    import gtsam

    gt, odom, stamps = world
    config = PoseGraphConfig(outlier_guard="none", relinearize_threshold=1e-3)
    graph = run(PoseGraph(config), keyframes(odom, stamps), loops(gt, stamps, N, metric=True))
    batch = gtsam.NonlinearFactorGraph()
    for factor in graph._solver.base_factors:
        batch.add(factor)
    for loop in graph._solver.loops:
        batch.add(loop.factor)
    initial = gtsam.Values()
    ext = graph.config.extrinsic
    for k in range(len(odom)):
        initial.insert(gtsam.symbol("x", k), gtsam.Pose3(odom[k] @ ext))
    result = gtsam.LevenbergMarquardtOptimizer(batch, initial).optimize()
    est = graph.estimate()
    for k in range(len(odom)):
        np.testing.assert_allclose(
            est[k], result.atPose3(gtsam.symbol("x", k)).matrix() @ invert(ext), atol=1e-3
        )


def test_scale_free_directions_recover_geometry(world) -> None:
    """Yaw drift only: rotation + translation direction loops straighten the trajectory."""
    gt, _, stamps = world
    odom = yaw_only_odometry(gt)
    config = PoseGraphConfig(scale_from_triangulation=False)
    graph = run(PoseGraph(config), keyframes(odom, stamps), loops(gt, stamps, N, metric=False))
    assert graph.stats.loops_metric == 0
    assert ate(gt, graph.estimate()) < 0.1 * ate(gt, odom)
    # exact odometry + exact directions: nothing moves
    exact = run(PoseGraph(config), keyframes(gt, stamps), loops(gt, stamps, N, metric=False))
    assert ate(gt, exact.estimate()) < 1e-4


def test_scale_free_with_translated_extrinsic(world) -> None:
    """Loops between camera frames with the td2 extrinsic (lever arm) are handled in camera frames."""
    gt, odom, stamps = world
    ext = load_dataset_config("td2").body_t_camera
    config = PoseGraphConfig(body_t_camera=tuple(float(v) for v in ext.ravel()))
    graph = run(PoseGraph(config), keyframes(gt, stamps), loops(gt, stamps, N, metric=False, ext=ext))
    assert ate(gt, graph.estimate()) < 1e-4
    drifting = run(PoseGraph(config), keyframes(odom, stamps), loops(gt, stamps, N, metric=False, ext=ext))
    assert ate(gt, drifting.estimate()) < 0.25 * ate(gt, odom)
    # the wrong extrinsic (default optical, no lever arm) on exact data does move the poses
    wrong = run(
        PoseGraph(PoseGraphConfig()), keyframes(gt, stamps), loops(gt, stamps, N, metric=False, ext=ext)
    )
    assert ate(gt, wrong.estimate()) > 10 * ate(gt, graph.estimate())


@pytest.mark.parametrize("metric", [True, False])
def test_outlier_guard_keeps_the_map(world, metric: bool) -> None:
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=metric)
    bad = false_loop(closures, metric=metric)
    with_bad = sorted([*closures, bad], key=lambda c: c.query_id)
    kfs = keyframes(odom, stamps)
    plain = dict(robust_kernel="none", scale_from_triangulation=False)
    clean = ate(gt, run(PoseGraph(PoseGraphConfig(**plain)), kfs, closures).estimate())
    guarded = run(PoseGraph(PoseGraphConfig(outlier_guard="gnc", **plain)), kfs, with_bad)
    unguarded = run(PoseGraph(PoseGraphConfig(outlier_guard="none", **plain)), kfs, with_bad)
    assert abs(ate(gt, guarded.estimate()) - clean) < 0.05 * clean
    assert ate(gt, unguarded.estimate()) > 1.5 * clean  # without the guard the false loop bends the map
    rejected = [(e.closure.query_id, e.closure.match_id) for e in guarded.loop_edges() if not e.active]
    assert rejected == [(bad.query_id, bad.match_id)]
    assert guarded.stats.loops_rejected == 1 and guarded.stats.gnc_runs >= 1


def test_huber_kernel_limits_a_false_loop(world) -> None:
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=True)
    with_bad = sorted([*closures, false_loop(closures, metric=True)], key=lambda c: c.query_id)
    kfs = keyframes(odom, stamps)
    base = dict(outlier_guard="none", scale_from_triangulation=False)
    clean = ate(gt, run(PoseGraph(PoseGraphConfig(robust_kernel="none", **base)), kfs, closures).estimate())
    bent = ate(gt, run(PoseGraph(PoseGraphConfig(robust_kernel="none", **base)), kfs, with_bad).estimate())
    assert bent > 5 * clean
    robust = {
        kernel: ate(
            gt, run(PoseGraph(PoseGraphConfig(robust_kernel=kernel, **base)), kfs, with_bad).estimate()
        )
        for kernel in ("huber", "cauchy", "dcs")
    }
    assert all(value < 0.5 * bent for value in robust.values()), robust
    assert robust["huber"] < 2 * clean and robust["cauchy"] < 1.1 * clean, robust


def test_triangulate_loop_scale_known_answer() -> None:
    rng = np.random.default_rng(3)
    rot = quaternion_to_matrix(rng.normal(size=4))
    cam_q = make_pose([0.0, 0.0, 0.0])
    cam_q2 = make_pose([0.5, 0.0, 0.1], quaternion_to_matrix([0.0, 0.05, 0.0, 1.0]))
    cam_m = make_pose([1.0, 0.2, 3.0], rot)
    cam_m2 = cam_m @ make_pose([0.0, 0.1, 0.4])
    T1, T2 = invert(cam_q) @ cam_m, invert(cam_q2) @ cam_m2
    s, s2 = triangulate_loop_scale(
        T1[:3, 3] / np.linalg.norm(T1[:3, 3]),
        T1[:3, :3],
        T2[:3, 3] / np.linalg.norm(T2[:3, 3]),
        invert(cam_q) @ cam_q2,
        (invert(cam_m) @ cam_m2)[:3, 3],
    )
    assert s == pytest.approx(np.linalg.norm(T1[:3, 3]), rel=1e-9)
    assert s2 == pytest.approx(np.linalg.norm(T2[:3, 3]), rel=1e-9)
    # parallel rays (moving straight towards the match) cannot be triangulated
    ahead = make_pose([0.0, 0.0, 5.0])
    step = make_pose([0.0, 0.0, 0.5])
    d = np.array([0.0, 0.0, 1.0])
    assert triangulate_loop_scale(d, np.eye(3), d, step, np.zeros(3)) is None
    assert ahead is not None


def test_triangulated_scale_in_graph(world) -> None:
    gt, odom, stamps = world
    graph = run(PoseGraph(PoseGraphConfig()), keyframes(odom, stamps), loops(gt, stamps, N, metric=False))
    tri = [e for e in graph.loop_edges() if e.scale is not None]
    assert len(tri) >= 10 and all(e.metric for e in tri)
    for e in tri:
        true = np.linalg.norm(camera_relative_pose(gt[e.closure.query_id], gt[e.closure.match_id])[:3, 3])
        assert e.scale == pytest.approx(true, rel=0.07)  # odometry baselines carry a 6 % scale error


def test_persistence_rebuilds_same_graph(world, tmp_path: Path) -> None:
    gt, odom, stamps = world
    path = tmp_path / "new" / "dir" / "graph.db"
    closures = loops(gt, stamps, N, metric=False)
    closures.append(false_loop(closures, metric=False))
    closures.sort(key=lambda c: c.query_id)
    with PoseGraph.open(path, PoseGraphConfig()) as graph:
        run(graph, keyframes(odom, stamps), closures)
        before = graph.estimate()
        edges = [(e.closure.query_id, e.closure.match_id, e.active) for e in graph.loop_edges()]
    with PoseGraph.open(path, PoseGraphConfig()) as again:
        after = again.estimate()
        assert [(e.closure.query_id, e.closure.match_id, e.active) for e in again.loop_edges()] == edges
        assert sorted(after) == sorted(before)
        for k, pose in before.items():
            np.testing.assert_allclose(after[k], pose, atol=1e-9)
        # it goes on: new keyframes append to the same file
        nxt = Keyframe(
            id=len(odom), stamp_ns=stamps[-1] + 100_000_000, pose=odom[-1] @ make_pose([0.5, 0, 0])
        )
        assert again.add_keyframe(nxt)
    with PoseGraph.open(path) as third:
        assert len(third) == len(odom) + 1
    with PoseGraph.open("") as memory:
        assert len(memory) == 0


def test_corrupt_or_foreign_file_is_a_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(PoseGraphStoreError, match="not a readable pose-graph database"):
        PoseGraph.open(junk)
    foreign = tmp_path / "foreign.db"
    with sqlite3.connect(foreign) as conn:
        conn.execute("CREATE TABLE people (name TEXT)")
    with pytest.raises(PoseGraphStoreError, match="another kind"):
        PoseGraph.open(foreign)
    broken = tmp_path / "broken.db"
    with PoseGraph.open(broken) as graph:
        graph.add_keyframe(Keyframe(id=0, stamp_ns=0))
    with sqlite3.connect(broken) as conn:
        conn.execute("UPDATE keyframes SET pose = ?", (b"short",))
    with pytest.raises(PoseGraphStoreError, match="corrupt keyframe pose"):
        PoseGraph.open(broken)


def test_pending_loops_wait_for_keyframes(world) -> None:
    gt, odom, stamps = world
    kfs = keyframes(odom, stamps)
    closure = loops(gt, stamps, N, metric=True)[0]
    graph = PoseGraph(PoseGraphConfig(max_pending_loops=2))
    for kf in kfs[: closure.query_id]:
        graph.add_keyframe(kf)
    assert graph.add_loop(closure) is LoopOutcome.PENDING
    assert graph.pending_loops == 1 and graph.stats.loops == 0
    graph.add_keyframe(kfs[closure.query_id])
    assert graph.pending_loops == 0 and graph.stats.loops == 1
    assert graph.add_loop(closure) is LoopOutcome.DUPLICATE
    # bounded: the oldest waiting loop is dropped
    for q in (1000, 1001, 1002):
        assert graph.add_loop(dataclasses.replace(closure, query_id=q)) is LoopOutcome.PENDING
    assert graph.pending_loops == 2 and graph.stats.pending_dropped == 1


def test_invalid_input_is_rejected() -> None:
    graph = PoseGraph()
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="finite rigid"):
        graph.add_keyframe(Keyframe(id=0, stamp_ns=0, pose=bad))
    assert graph.add_keyframe(Keyframe(id=0, stamp_ns=0))
    assert not graph.add_keyframe(Keyframe(id=0, stamp_ns=0))
    assert graph.add_keyframe(Keyframe(id=2, stamp_ns=1, pose=make_pose([0.5, 0, 0])))
    with pytest.raises(InvalidInputError, match="ids must increase"):
        graph.add_keyframe(Keyframe(id=1, stamp_ns=2))
    with pytest.raises(InvalidInputError, match="zero translation"):
        graph.add_loop(LoopClosure(query_id=2, match_id=0, query_stamp_ns=1, match_stamp_ns=0))
    with pytest.raises(InvalidInputError, match="itself"):
        graph.add_loop(LoopClosure(query_id=2, match_id=2, query_stamp_ns=1, match_stamp_ns=1))
    with pytest.raises(InvalidInputError, match="finite rigid"):
        graph.add_loop(
            LoopClosure(
                query_id=2, match_id=0, query_stamp_ns=1, match_stamp_ns=0, T_query_match=2 * np.eye(4)
            )
        )
    assert len(graph) == 2 and graph.keyframe_ids == [0, 2]
    assert [p.stamp_ns for p in graph.trajectory()] == [0, 1]


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="robust_kernel"):
        PoseGraphConfig(robust_kernel="tukey")
    with pytest.raises(ValueError, match="outlier_guard"):
        PoseGraphConfig(outlier_guard="magic")
    with pytest.raises(ValueError, match="loop_sigma_rot"):
        PoseGraphConfig(loop_sigma_rot=0.0)
    with pytest.raises(ValueError, match="body_t_camera"):
        PoseGraphConfig(body_t_camera=(1.0,) * 16)


def test_keyframe_covariance_weights_odometry(world) -> None:
    """A valid covariance increment replaces the sigmas: a loose step absorbs the loop correction."""
    gt, odom, stamps = world
    kfs = keyframes(odom, stamps)
    loose_step = 45
    covs, total = [], np.zeros((6, 6))
    for k in range(len(kfs)):
        total = total + np.diag([0.05**2] * 3 + [0.01**2] * 3) * (1e4 if k == loose_step else 1.0)
        covs.append(total.copy())
    kfs = [dataclasses.replace(kf, covariance=covs[k]) for k, kf in enumerate(kfs)]
    closures = loops(gt, stamps, N, metric=True)
    base = dict(scale_from_triangulation=False)
    with_cov = run(PoseGraph(PoseGraphConfig(use_keyframe_covariance=True, **base)), kfs, closures).estimate()
    without = run(PoseGraph(PoseGraphConfig(**base)), kfs, closures).estimate()

    def step_change(est: dict[int, np.ndarray]) -> float:
        rel = invert(est[loose_step - 1]) @ est[loose_step]
        return float(np.linalg.norm(rel[:3, 3] - (invert(odom[loose_step - 1]) @ odom[loose_step])[:3, 3]))

    assert step_change(with_cov) > 5 * step_change(without)


def test_write_tum_round_trip(tmp_path: Path) -> None:
    from evo.tools import file_interface

    poses = [
        make_pose([1.0, 2.0, 3.0], quaternion_to_matrix([0.1, 0.2, 0.3, 0.9])),
        make_pose([4.0, 5.0, 6.0]),
    ]
    stamps = [1_700_000_000_123_456_789, 1_700_000_001_000_000_001]
    path = tmp_path / "out" / "traj.tum"
    write_tum(path, stamps, poses)
    assert (
        path.read_text()
        .splitlines()[0]
        .startswith("1700000000.123456789 1.000000000 2.000000000 3.000000000")
    )
    traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(traj.positions_xyz, [p[:3, 3] for p in poses], atol=1e-9)
    np.testing.assert_allclose(traj.poses_se3[0][:3, :3], poses[0][:3, :3], atol=1e-8)
    with pytest.raises(ValueError, match="one stamp per pose"):
        write_tum(path, stamps[:1], poses)


def test_set_extrinsic_rebuilds_and_persists(world, tmp_path: Path) -> None:
    gt, odom, stamps = world
    ext = load_dataset_config("td2").body_t_camera
    closures = loops(gt, stamps, N, metric=False, ext=ext)
    right = run(
        PoseGraph(PoseGraphConfig(body_t_camera=tuple(float(v) for v in ext.ravel()))),
        keyframes(odom, stamps),
        closures,
    )
    path = tmp_path / "graph.db"
    with PoseGraph.open(path) as graph:
        run(graph, keyframes(odom, stamps), closures)
        assert graph.add_loop(dataclasses.replace(closures[0], query_id=999)) is LoopOutcome.PENDING
        assert graph.set_extrinsic(ext)
        assert not graph.set_extrinsic(ext)
        assert graph.pending_loops == 1
        np.testing.assert_allclose(graph.body_t_camera, ext)
        for k, pose in right.estimate().items():
            np.testing.assert_allclose(graph.estimate()[k], pose, atol=1e-9)
    with PoseGraph.open(path) as again:  # default config: the stored extrinsic wins
        np.testing.assert_allclose(again.body_t_camera, ext)
        assert ate(gt, again.estimate()) == pytest.approx(ate(gt, right.estimate()), abs=1e-9)
    with pytest.raises(ValueError, match="rigid"):
        PoseGraph().set_extrinsic(np.zeros((4, 4)))


def test_a_batch_of_loops_is_one_update_with_the_outcomes_of_single_adds() -> None:
    gt, odom, stamps = circle_world(20, radius=3.0, lap2_radius=3.4)
    kfs = keyframes(odom, stamps)
    closures = loops(gt, stamps, 20, metric=False, every=2)
    one, batched = PoseGraph(), PoseGraph()
    held = closures[-1].query_id  # keyframes from here on arrive after the loops
    for kf in kfs[:held]:
        one.add_keyframe(kf)
        batched.add_keyframe(kf)
    late = [c for c in closures if c.query_id >= held]
    singles = [one.add_loop(c) for c in closures]
    outcomes = batched.add_loops([*closures, closures[0]])  # a duplicate inside the batch
    assert outcomes[:-1] == singles and outcomes[-1] is LoopOutcome.DUPLICATE
    assert singles.count(LoopOutcome.PENDING) == len(late) >= 1
    for graph in (one, batched):
        for kf in kfs[held:]:
            graph.add_keyframe(kf)  # the pending loop enters with its keyframe
        assert graph.stats.loops == len(closures) and graph.pending_loops == 0
    assert ate(gt, batched.estimate()) == pytest.approx(ate(gt, one.estimate()), abs=0.02)
    assert ate(gt, batched.estimate()) < 0.7 * ate(gt, odom)
    bad = dataclasses.replace(closures[0], query_id=closures[0].match_id)
    with pytest.raises(InvalidInputError):
        batched.add_loops([closures[1], bad])  # checked before any is added
