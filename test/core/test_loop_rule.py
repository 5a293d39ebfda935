"""The loop rule: selection per keyframe, verified score, accept rule; one copy for node and evaluation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.loop_rule import VERIFIED_SCORES, LoopRule, verified_rank
from loopgnn_ros.core.verify import Verification

ROOT = Path(__file__).resolve().parents[2]


def _turned(deg: float) -> np.ndarray:
    a = np.radians(deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.0, 0.0, 1.0]
    return T


def test_verified_rank_gates_and_orders() -> None:
    assert VERIFIED_SCORES == ("inlier-ratio", "clique", "fused")
    assert verified_rank(0.3, True, 0.8, "fused") == pytest.approx(1.75)  # 1 + 0.9 * 0.8 + 0.1 * 0.3
    assert verified_rank(0.3, True, 0.8, "fused", gnn_weight=0.5) == pytest.approx(1.55)  # their mean
    assert verified_rank(0.3, True, 0.8) == pytest.approx(1.8)  # the paper's: 1 + inlier ratio
    assert verified_rank(0.3, True, 0.8, "clique") == pytest.approx(1.3)  # RANSAC gates, the score orders
    assert verified_rank(0.99, False, 0.9, "clique") == 0.0 == verified_rank(0.99, False, 0.9)
    assert verified_rank(1.7, True, 0.6, "clique") == 2.0  # scores clip to [0, 1]: accepted stay in [1, 2]
    with pytest.raises(ValueError, match="verified score"):
        verified_rank(0.5, True, 0.5, "product")
    assert LoopRule(verified_score="fused", gnn_weight=0.5).rank(0.3, True, 0.8) == pytest.approx(1.55)


def test_select_takes_the_best_above_threshold_and_followed_loops_within_the_budget() -> None:
    scores = np.array([0.95, 0.2, 0.91, 0.99, 0.4, 0.93], dtype=np.float32)
    sims = np.array([0.1, 0.9, 0.2, 0.3, 0.8, 0.4], dtype=np.float32)
    rule = LoopRule(score_threshold=0.9, max_verifications=10)
    order, chosen = rule.select(scores, sims, lambda k: False)
    assert order == [3, 0, 5, 2, 4, 1]  # best score first
    assert chosen == [3, 0, 5, 2]  # every candidate at or above the threshold
    # a candidate continuing a confirmed loop is verified whatever its score; the guide is asked only
    # about candidates the score does not pick
    asked: list[int] = []

    def continues(k: int) -> bool:
        asked.append(k)
        return k == 1

    assert rule.select(scores, sims, continues)[1] == [3, 0, 5, 2, 1]
    assert asked == [4, 1]
    # the budget counts followed loops too and keeps the best
    assert LoopRule(score_threshold=0.9, max_verifications=3).select(scores, sims, continues)[1] == [3, 0, 5]
    assert LoopRule(score_threshold=0.0, max_verifications=0).select(scores, sims, continues)[1] == order
    # equal scores: the higher VLAD similarity first
    tied = np.array([0.9, 0.9], dtype=np.float32)
    assert LoopRule(score_threshold=0.5).order(tied, np.array([0.1, 0.7], dtype=np.float32)) == [1, 0]


def test_accepts_needs_ransac_a_pose_the_rotation_and_the_verified_score() -> None:
    rule = LoopRule(max_rotation_deg=30.0, min_verified_score=0.0)
    assert rule.accepts(0.1, True, 0.2, _turned(20.0))  # min_verified_score 0: every RANSAC-accepted pair
    assert rule.accepts(0.1, True, 0.2, _turned(30.0))  # the limit itself is allowed
    assert not rule.accepts(0.9, True, 0.9, _turned(31.0))  # turned too far
    assert not rule.accepts(0.9, True, 0.9, None)  # no pose recovered
    assert not rule.accepts(0.9, False, 0.9, _turned(0.0))  # RANSAC rejected it
    assert LoopRule(min_verified_score=0.0).accepts(0.9, True, 0.9, _turned(170.0))  # 0 = no rotation limit
    assert rule.confirms(True, _turned(10.0)) and not rule.confirms(True, _turned(40.0))
    strict = LoopRule(verified_score="fused", gnn_weight=0.5, min_verified_score=0.9)
    assert strict.accepts(0.95, True, 0.85, _turned(5.0))  # (0.95 + 0.85) / 2 = 0.9
    assert not strict.accepts(0.7, True, 0.99, _turned(5.0))  # a replica RANSAC likes, the clique does not
    assert strict.confirms(True, _turned(5.0))  # ... but it still guides verification of what follows
    paper = LoopRule(verified_score="inlier-ratio", min_verified_score=0.9)
    assert paper.accepts(0.1, True, 0.95, _turned(5.0)) and not paper.accepts(0.99, True, 0.85, _turned(5.0))


def _outcome(accepted: bool, ratio: float = 0.95) -> Verification:
    return Verification(
        accepted, ratio, 100, 105, _turned(5.0) if accepted else None, "" if accepted else "no"
    )


def test_verify_in_order_stops_at_the_closure_that_reaches_the_count_whatever_the_batch() -> None:
    scores = np.full(6, 0.95, dtype=np.float32)
    table = {
        0: _outcome(False),
        1: _outcome(True),
        2: _outcome(True, 0.5),
        3: _outcome(True),
        4: _outcome(True),
    }
    table[5] = _outcome(True)
    rule = LoopRule(stop_after_accepted=2)  # candidate 2 passes RANSAC but not min_verified_score
    results = {}
    for batch in (1, 2, 4, 10):
        calls: list[list[int]] = []

        def verify(part: list[int], calls: list[list[int]] = calls) -> list[Verification]:
            calls.append(part)
            return [table[k] for k in part]

        results[batch] = rule.verify_in_order([0, 1, 2, 3, 4, 5], scores, verify, batch)
        assert all(len(part) <= batch for part in calls)
        assert [k for part in calls for k in part][:4] == [0, 1, 2, 3]  # in order, never past a needed one
    assert all(list(r) == [0, 1, 2, 3] for r in results.values())  # what came after 3 is dropped
    everything = LoopRule(stop_after_accepted=0).verify_in_order([0, 1, 2, 3, 4], scores, verify, 1)
    assert list(everything) == [0, 1, 2, 3, 4]
    assert list(LoopRule(stop_after_accepted=9).verify_in_order([3, 0], scores, verify, 2)) == [3, 0]
    assert LoopRule(stop_after_accepted=2).verify_in_order([], scores, verify, 2) == {}


def test_bad_rules_are_refused() -> None:
    with pytest.raises(ValueError, match="verified_score"):
        LoopRule(verified_score="product")
    with pytest.raises(ValueError, match=">= 0"):
        LoopRule(max_verifications=-1)
    with pytest.raises(ValueError, match=">= 0"):
        LoopRule(stop_after_accepted=-1)
    with pytest.raises(ValueError, match="gnn_weight"):
        LoopRule(gnn_weight=1.5)
    with pytest.raises(ValueError, match="verified_score"):
        DetectorConfig(verified_score="nope")


def test_node_parameters_evaluation_and_shipped_file_define_one_rule() -> None:
    from loopgnn_ros.learn.methods.settings import EvalSettings
    from loopgnn_ros.nodes.param_files import load_parameter_file
    from loopgnn_ros.nodes.params import unflatten

    rule = LoopRule(
        score_threshold=0.7,
        max_verifications=4,
        stop_after_accepted=2,
        verified_score="clique",
        min_verified_score=0.3,
    )
    # the rule's fields are the detector's parameters of the same names
    assert DetectorConfig(**dataclasses.asdict(rule)).rule == rule
    shipped = unflatten(DetectorConfig, load_parameter_file(ROOT / "config" / "detector.yaml", "detector"))
    assert shipped.rule == DetectorConfig().rule == EvalSettings().rule
