"""The paper protocol's pick of loopgnn-ransac: the paper's top fraction always, the rest within budgets."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.learn.methods import EvalSettings, PairScores
from loopgnn_ros.learn.methods.gnn import GnnRansacMethod, top_fraction
from loopgnn_ros.learn.methods.scores import Verified

N_KEYFRAMES, LAG = 120, 30


class _Data:
    """The part of ``SequenceData`` loopgnn-ransac uses: settings, memoised GNN scores, verification."""

    name = "stub"

    def __init__(self, settings: EvalSettings, pairs: PairScores) -> None:
        self.settings = settings
        self.memo: dict[Any, Any] = {("gnn", "loopgnn", settings.extractor, settings.retrieval): pairs}
        self.asked: list[tuple[int, int]] = []

    def verify_many(self, extractor: str, pairs: list[tuple[int, int]]) -> list[Verified]:
        # a revisit LAG keyframes back (within 2 ids) is a loop RANSAC confirms; nothing else is
        self.asked += pairs
        return [
            Verified(True, 0.95, np.eye(4)) if abs(q - m - LAG) <= 2 else Verified(False, 0.1, None)
            for q, m in pairs
        ]

    def progress(self, items: Any, desc: str) -> Any:
        return items


def _pairs(seed: int = 0) -> PairScores:
    """Every keyframe's 8 candidates: a revisit band LAG back and others; only the first band scores high,
    so the rest of the revisit is found by following it."""
    rng = np.random.default_rng(seed)
    records = []
    for q in range(LAG + 6, N_KEYFRAMES):
        band = [q - LAG + d for d in (-2, -1, 0, 1, 2)]
        others = rng.choice(np.arange(0, q - LAG - 3), size=3, replace=False).tolist()
        records += [(q, m, 0.99 if q == LAG + 6 else float(rng.uniform(0.3, 0.6))) for m in band]
        records += [(q, m, float(rng.uniform(0.0, 1.0))) for m in others]
    return PairScores.from_records(records)


def _run(**kw: float) -> tuple[PairScores, _Data]:
    settings = EvalSettings(protocol="paper", ransac_fraction=0.02, progress=False, **kw)
    base = _pairs()
    data = _Data(settings, base)
    out = GnnRansacMethod().run(data)  # type: ignore[arg-type]
    assert len(data.asked) == int(out.verified.sum())  # each verified pair verified once
    return out, data


def test_paper_pick_keeps_the_top_fraction_and_respects_its_budgets() -> None:
    base = _pairs()
    n = len(base)
    top = np.zeros(n, dtype=bool)
    top[top_fraction(base.score, 0.02)] = True
    free, _ = _run(ransac_budget=0.0, ransac_running_budget=0.0)
    assert np.all(free.verified[top])
    assert free.verified.sum() > 0.5 * n  # following the revisit band verifies most pairs when unbounded
    for budget, running in ((0.2, 0.0), (0.0, 0.3), (0.2, 0.4), (0.01, 0.0)):
        out, _ = _run(ransac_budget=budget, ransac_running_budget=running)
        verified = out.verified
        assert np.all(verified[top]), "the paper's top fraction is never cut"
        assert not np.any(verified & ~free.verified), "a budget only drops pairs from the unbounded pick"
        if budget:
            assert verified.sum() <= max(math.floor(budget * n), top.sum())
        if running:
            # pairs beyond the top fraction, keyframe by keyframe: at most (running - fraction) of those seen
            keyframes = np.unique(base.query)
            seen = np.cumsum([np.count_nonzero(base.query == q) for q in keyframes])
            extra = np.cumsum([np.count_nonzero(verified[(base.query == q) & ~top]) for q in keyframes])
            assert np.all(extra <= (running - 0.02) * seen + 1e-9)
        assert verified.sum() < free.verified.sum()
    tight, _ = _run(ransac_budget=0.01, ransac_running_budget=0.0)  # below the top fraction: only it
    np.testing.assert_array_equal(tight.verified, top)


def test_paper_pick_budgets_are_validated() -> None:
    with pytest.raises(ValueError, match="ransac_budget"):
        EvalSettings(ransac_budget=1.5)
    with pytest.raises(ValueError, match="ransac_running_budget"):
        EvalSettings(ransac_running_budget=-0.1)
    assert dataclasses.replace(EvalSettings(), ransac_budget=0.0).ransac_budget == 0.0
