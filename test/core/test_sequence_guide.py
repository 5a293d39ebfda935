"""Tests of the sequence guide: which candidates a confirmed loop makes worth verifying."""

from __future__ import annotations

import numpy as np
import pytest

from loopgnn_ros.core.sequence_guide import SequenceGuide, SequenceGuideConfig, neighbour_ranks


def test_follows_a_confirmed_loop_within_depth_and_width() -> None:
    guide = SequenceGuide(SequenceGuideConfig(depth=2, width=3, min_inlier_ratio=0.8))
    guide.observe(100, 40, accepted=True, inlier_ratio=0.9)
    assert not guide.suggests(100, 41)  # the same keyframe is never guided by its own loops
    assert guide.suggests(101, 43) and guide.suggests(101, 37)
    assert not guide.suggests(101, 44) and not guide.suggests(101, 36)
    assert guide.suggests(102, 40)
    assert not guide.suggests(103, 40)  # three keyframes later the loop is forgotten
    assert guide.suggested == 3


def test_only_strong_accepted_loops_guide() -> None:
    guide = SequenceGuide(SequenceGuideConfig(depth=4, width=4, min_inlier_ratio=0.85))
    guide.observe(10, 1, accepted=False, inlier_ratio=0.95)
    guide.observe(10, 2, accepted=True, inlier_ratio=0.84)
    assert not guide.suggests(11, 2)
    guide.observe(11, 3, accepted=True, inlier_ratio=0.85)
    assert guide.suggests(12, 5)


def test_a_chain_of_loops_keeps_the_guide_going() -> None:
    guide = SequenceGuide(SequenceGuideConfig(depth=1, width=1, min_inlier_ratio=0.5))
    guide.observe(0, 100, accepted=True, inlier_ratio=0.9)
    for q in range(1, 20):  # a revisit driven backwards: the match id goes down one per keyframe
        assert guide.suggests(q, 100 - q)
        guide.observe(q, 100 - q, accepted=True, inlier_ratio=0.9)
    assert not guide.suggests(21, 80)


def test_disabled_guide_and_bad_input() -> None:
    off = SequenceGuide(SequenceGuideConfig(depth=0))
    off.observe(1, 0, accepted=True, inlier_ratio=1.0)
    assert not off.config.enabled and not off.suggests(2, 0)
    guide = SequenceGuide()
    guide.observe(5, 0, accepted=True, inlier_ratio=1.0)
    with pytest.raises(ValueError, match="older"):
        guide.observe(4, 0, accepted=True, inlier_ratio=1.0)
    for bad in ({"depth": -1}, {"width": -2}, {"min_inlier_ratio": 1.5}):
        with pytest.raises(ValueError):
            SequenceGuideConfig(**bad)


def test_neighbour_ranks_known_answer() -> None:
    config = SequenceGuideConfig(min_inlier_ratio=0.85, rank_width=5, rank_step=0.05)
    # a strong loop to 10 (rank 1.9), a weak one to 40, a rejected pair to 22, unverified candidates
    ids = [10, 12, 16, 14, 40, 41, 22, 23, 9]
    ranks = [1.9, 0.5, 0.7, 0.95, 1.8, 0.3, 0.0, 0.2, 0.99]
    verified = [True, False, False, False, True, False, True, False, False]
    ratios = [0.95, 0, 0, 0, 0.8, 0, 0.2, 0, 0]
    confirmed = [True, False, False, False, True, False, False, False, False]
    got = neighbour_ranks(
        config, match_ids=ids, ranks=ranks, verified=verified, inlier_ratios=ratios, confirmed=confirmed
    )
    want = [1.9, 1.8, 0.7, 1.7, 1.8, 0.3, 0.0, 0.2, 1.85]
    # 12 and 14 and 9 sit 2, 4 and 1 ids from the strong loop; 16 is 6 away; 41 is next to a weak loop;
    # a rejected pair (22) lifts nothing and verified pairs keep their rank
    np.testing.assert_allclose(got, want)
    off = SequenceGuideConfig(rank_width=0)
    same = neighbour_ranks(
        off, match_ids=ids, ranks=ranks, verified=verified, inlier_ratios=ratios, confirmed=confirmed
    )
    np.testing.assert_allclose(same, ranks)
    # the best of two strong loops wins, and a rank is never lowered
    two = neighbour_ranks(
        config,
        match_ids=[5, 7, 9, 6],
        ranks=[1.6, 1.95, 0.1, 1.99],
        verified=[True, True, False, False],
        inlier_ratios=[0.9, 0.99, 0, 0],
        confirmed=[True, True, False, False],
    )
    np.testing.assert_allclose(two, [1.6, 1.95, 1.85, 1.99])
