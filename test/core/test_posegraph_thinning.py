"""The guard's shortcuts (quick rejection, hysteresis of judged loops) and `loop_redundancy_hops`."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from posegraph_synth import ate, circle_world, keyframes, loops

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, camera_relative_pose, make_pose
from loopgnn_ros.core.posegraph import PoseGraph, PoseGraphConfig
from loopgnn_ros.core.posegraph.gnc import GuardedLoop, inconsistent_factors, inlier_threshold
from loopgnn_ros.core.posegraph.results import LoopOutcome
from loopgnn_ros.core.types import Keyframe, LoopClosure

N = 60
PLAIN = dict(scale_from_triangulation=False)  # the default Huber kernel: what holds a far-off loop back


@pytest.fixture(scope="module")
def world() -> tuple[np.ndarray, np.ndarray, list[int]]:
    return circle_world(N)


def run(graph: PoseGraph, kfs: list[Keyframe], closures: list[LoopClosure]) -> list[LoopOutcome]:
    by_query: dict[int, list[LoopClosure]] = {}
    for c in closures:
        by_query.setdefault(c.query_id, []).append(c)
    outcomes: list[LoopOutcome] = []
    for kf in kfs:
        graph.add_keyframe(kf)
        outcomes += graph.add_loops(by_query.get(kf.id, []))
    return outcomes


def wrong(closure: LoopClosure, match_id: int) -> LoopClosure:
    """A confident scale-free loop to a keyframe far from the true match."""
    return dataclasses.replace(closure, match_id=match_id, T_query_match=make_pose([0.3, 0.0, 1.0]))


def rejected(graph: PoseGraph) -> list[tuple[int, int]]:
    return [(e.closure.query_id, e.closure.match_id) for e in graph.loop_edges() if not e.active]


def test_a_wrong_loop_into_a_looped_consistent_window_is_rejected_without_gnc(world) -> None:
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False, every=1)
    bad = wrong(closures[30], closures[30].match_id - 25)  # half-way through lap 2: both ends looped
    graph = PoseGraph(PoseGraphConfig(**PLAIN))
    run(graph, keyframes(odom, stamps), sorted([*closures, bad], key=lambda c: c.query_id))
    assert rejected(graph) == [(bad.query_id, bad.match_id)]
    assert graph.stats.quick_rejections == 1
    reference = PoseGraph(PoseGraphConfig(**PLAIN))
    run(reference, keyframes(odom, stamps), closures)
    assert abs(ate(gt, graph.estimate()) - ate(gt, reference.estimate())) < 1e-3


def test_a_wrong_first_loop_of_a_revisit_is_left_to_gnc(world) -> None:
    """No loop at its ends yet: the loop may be a drift correction the kernel holds back, so GNC judges."""
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False, every=1)
    bad = wrong(closures[0], closures[0].match_id + 25)
    graph = PoseGraph(PoseGraphConfig(**PLAIN))
    run(graph, keyframes(odom, stamps), [bad, *closures[1:]])
    assert (bad.query_id, bad.match_id) in rejected(graph)
    assert graph.stats.quick_rejections == 0 and graph.stats.gnc_runs >= 1


class _Factor:
    """A stand-in for a gtsam factor of a given error (the guard's check reads error, dim and keys)."""

    def __init__(self, error: float) -> None:
        self.value = error

    def error(self, values: Any) -> float:
        return self.value

    def dim(self) -> int:
        return 6

    def keys(self) -> list[int]:
        return [1, 2]


def _loop(error: float, *, active: bool, judged_error: float | None) -> GuardedLoop:
    closure = LoopClosure(query_id=2, match_id=1, query_stamp_ns=2, match_stamp_ns=1)
    return GuardedLoop(
        closure=closure,
        factor=None,
        gaussian=_Factor(error),
        metric=True,
        scale=None,
        active=active,
        judged=judged_error is not None,
        judged_error=judged_error,
    )


@pytest.mark.parametrize(
    ("ratio", "active", "judged_ratio", "contradicts"),
    [
        (1.1, True, None, True),  # a new accepted loop just outside its threshold
        (0.9, True, None, False),
        (1.9, True, 0.5, False),  # judged inside: the slack of two on the threshold
        (2.1, True, 0.5, True),
        (15.0, True, 8.0, False),  # GNC kept it 8x out: only twice that calls it back
        (17.0, True, 8.0, True),
        (0.9, False, 3.0, True),  # rejected outside, now inside
        (0.6, False, 0.8, False),  # rejected although inside: inside by half as much again first
        (0.3, False, 0.8, True),
        (1.2, False, None, False),
        (0.5, False, None, True),
    ],
)
def test_judged_loops_call_gnc_back_only_past_twice_their_judged_error(
    ratio: float, active: bool, judged_ratio: float | None, contradicts: bool
) -> None:
    threshold = inlier_threshold(0.99, 6)
    judged = None if judged_ratio is None else judged_ratio * threshold
    loop = _loop(ratio * threshold, active=active, judged_error=judged)
    bad_base, bad_loops = inconsistent_factors([], [loop], None, 0.99)
    assert bad_base == [] and (bad_loops == [loop]) is contradicts


def test_joined_within_counts_odometry_and_accepted_loops(world) -> None:
    _gt, odom, stamps = world
    graph = PoseGraph(PoseGraphConfig(**PLAIN))
    run(graph, keyframes(odom[:8], stamps[:8]), [])
    index, base, key = graph._solver.index, graph._solver.base_factors, graph._solver.index.keys
    assert index.joined_within(key[0], key[3], 3, base, set())
    assert not index.joined_within(key[0], key[4], 3, base, set())
    assert not index.joined_within(key[0], key[6], 2, base, set())
    T = camera_relative_pose(odom[7], odom[0], BODY_T_OPTICAL)  # what the odometry says: an inlier
    closure = LoopClosure(7, 0, stamps[7], stamps[0], T_query_match=T, metric_scale=True)
    assert graph.add_loops([closure]) == [LoopOutcome.ADDED] and graph.loop_edges()[0].active
    assert index.joined_within(key[0], key[6], 2, base, set())  # 0 -> 7 by the loop, 7 -> 6 by odometry
    assert index.joined_within(key[6], key[0], 2, base, set())


def test_redundant_loops_are_kept_out_of_the_graph_and_repeated_on_restart(world, tmp_path: Path) -> None:
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False, every=1)
    every = PoseGraph(PoseGraphConfig(**PLAIN))
    run(every, keyframes(odom, stamps), closures)
    cfg = PoseGraphConfig(loop_redundancy_hops=3, **PLAIN)
    path = tmp_path / "graph.db"
    thinned = PoseGraph.open(path, cfg)
    outcomes = run(thinned, keyframes(odom, stamps), closures)
    redundant = outcomes.count(LoopOutcome.REDUNDANT)
    assert redundant == thinned.stats.loops_redundant > len(closures) // 3
    assert thinned.stats.loops + redundant == len(closures) == every.stats.loops
    assert len(thinned.loop_edges()) == thinned.stats.loops
    assert ate(gt, thinned.estimate()) < 1.1 * ate(gt, every.estimate())
    assert ate(gt, thinned.estimate()) < 0.5 * ate(gt, odom)
    estimate = thinned.estimate()
    thinned.close()
    with PoseGraph.open(path, cfg) as again:
        assert again.stats.loops_redundant == redundant and again.stats.loops == thinned.stats.loops
        for k, pose in again.estimate().items():
            np.testing.assert_allclose(pose, estimate[k], atol=1e-6)
