"""The running score quantile behind ``score_quantile``: the paper's top fraction, made causal."""

from __future__ import annotations

import numpy as np
import pytest

from loopgnn_ros.core.loop_rule import LoopRule
from loopgnn_ros.core.score_quantile import ScoreQuantile


def test_threshold_is_the_upper_quantile_at_bin_resolution() -> None:
    rng = np.random.default_rng(0)
    scores = rng.uniform(0.0, 1.0, 20000)
    quantile = ScoreQuantile(bins=1000, min_count=10)
    for chunk in np.array_split(scores, 100):  # added keyframe by keyframe
        quantile.add(chunk)
    assert quantile.count == 20000
    for top in (0.005, 0.05, 0.5):
        t = quantile.threshold(top)
        exact = float(np.quantile(scores, 1.0 - top))
        assert exact - 1e-3 <= t <= exact + 1e-9  # errs towards verifying more, by at most one bin
        assert np.mean(scores >= t) >= top


def test_threshold_follows_low_score_worlds_and_waits_for_enough_scores() -> None:
    quantile = ScoreQuantile(bins=100, min_count=50)
    quantile.add(np.full(49, 0.3))
    assert quantile.threshold(0.01) == float("inf")  # too few scores yet
    quantile.add([0.3, np.nan, 0.62])  # NaN ignored
    assert quantile.count == 51
    assert quantile.threshold(0.01) == pytest.approx(0.62)  # the single best score is the top 1 %
    assert quantile.threshold(0.0) == float("inf")
    quantile.add([1.5, -2.0])  # clipped into the end bins
    assert quantile.threshold(1e-6) == pytest.approx(0.99)
    with pytest.raises(ValueError):
        ScoreQuantile(bins=1)


def test_select_verifies_above_the_quantile_floor_below_the_threshold() -> None:
    scores = np.array([0.7, 0.2, 0.96, 0.5], dtype=np.float32)
    sims = np.zeros(4, dtype=np.float32)
    rule = LoopRule(score_threshold=0.95, score_quantile=0.01)
    assert rule.select(scores, sims, lambda k: False)[1] == [2]
    assert rule.select(scores, sims, lambda k: False, quantile_floor=0.6)[1] == [2, 0]
    # a floor above the threshold changes nothing: the union of both picks
    assert rule.select(scores, sims, lambda k: False, quantile_floor=0.99)[1] == [2]
    with pytest.raises(ValueError, match="score_quantile"):
        LoopRule(score_quantile=1.0)
