"""The outlier guard on a local window (``guard_window``): the same decisions as on the whole graph."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from posegraph_synth import ate, circle_world, keyframes, loops

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.posegraph import PoseGraph, PoseGraphConfig
from loopgnn_ros.core.types import Keyframe, LoopClosure

N = 60
PLAIN = dict(robust_kernel="none", scale_from_triangulation=False)


@pytest.fixture(scope="module")
def world() -> tuple[np.ndarray, np.ndarray, list[int]]:
    return circle_world(N)


def run(cfg: PoseGraphConfig, kfs: list[Keyframe], closures: list[LoopClosure]) -> PoseGraph:
    graph = PoseGraph(cfg)
    by_query: dict[int, list[LoopClosure]] = {}
    for c in closures:
        by_query.setdefault(c.query_id, []).append(c)
    for kf in kfs:
        graph.add_keyframe(kf)
        graph.add_loops(by_query.get(kf.id, []))
    return graph


def wrong(closure: LoopClosure, match_id: int, *, query_id: int | None = None) -> LoopClosure:
    """A confident scale-free loop to a keyframe far from the true match."""
    q = closure.query_id if query_id is None else query_id
    return dataclasses.replace(
        closure, query_id=q, match_id=match_id, T_query_match=make_pose([0.3, 0.0, 1.0])
    )


def rejected(graph: PoseGraph) -> list[tuple[int, int]]:
    return [(e.closure.query_id, e.closure.match_id) for e in graph.loop_edges() if not e.active]


@pytest.mark.parametrize("window", [10, 20])
def test_local_window_decides_as_the_whole_graph(world, window: int) -> None:
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False)
    bad = wrong(closures[10], closures[10].query_id - N - 30)
    with_bad = sorted([*closures, bad], key=lambda c: c.query_id)
    kfs = keyframes(odom, stamps)
    whole = run(PoseGraphConfig(guard_window=0, **PLAIN), kfs, with_bad)
    local = run(PoseGraphConfig(guard_window=window, **PLAIN), kfs, with_bad)
    covering = run(PoseGraphConfig(guard_window=10 * N, **PLAIN), kfs, with_bad)
    assert rejected(whole) == rejected(local) == rejected(covering) == [(bad.query_id, bad.match_id)]
    assert local.stats.gnc_runs >= 1
    est_whole, est_covering = whole.estimate(), covering.estimate()
    for k in est_whole:  # a window covering the graph is the whole graph: the same problem
        np.testing.assert_allclose(est_covering[k], est_whole[k], atol=1e-9)
    assert abs(ate(gt, local.estimate()) - ate(gt, whole.estimate())) < 0.02 * ate(gt, whole.estimate())


def test_a_wrong_loop_far_from_the_newest_keyframes_is_rejected(world) -> None:
    """A late loop between two old keyframes, far from the newest ones, is judged on its own window."""
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False)
    graph = run(PoseGraphConfig(guard_window=10, **PLAIN), keyframes(odom, stamps), closures)
    assert rejected(graph) == []
    late = wrong(closures[3], 40, query_id=70)  # 70 and 40: about 5 m apart, 50 keyframes before the newest
    graph.add_loops([late, closures[-1]])  # the second is a duplicate
    assert rejected(graph) == [(70, 40)]
    assert graph.stats.loops_rejected == 1 and graph.stats.loops == len(closures) + 1


def test_a_batch_after_a_stretch_without_loops_is_judged_as_on_the_whole_graph(world) -> None:
    """Twenty keyframes without loops, then their loops in one batch with a wrong one (default window)."""
    gt, odom, stamps = world
    closures = loops(gt, stamps, N, metric=False)
    head = [c for c in closures if c.query_id < 100]
    tail = [c for c in closures if c.query_id >= 100]
    bad = wrong(tail[0], 5)
    decisions = []
    for window in (0, PoseGraphConfig().guard_window):
        graph = run(PoseGraphConfig(guard_window=window, **PLAIN), keyframes(odom, stamps), head)
        graph.add_loops([*tail, bad])
        decisions.append(rejected(graph))
    assert decisions == [[(bad.query_id, 5)]] * 2
