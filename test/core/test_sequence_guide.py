"""Tests of the sequence guide: which candidates a confirmed loop makes worth verifying."""

from __future__ import annotations

import pytest

from loopgnn_ros.core.sequence_guide import SequenceGuide, SequenceGuideConfig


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
