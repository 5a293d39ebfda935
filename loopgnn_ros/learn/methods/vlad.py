"""The ``vlad`` baseline: score = VLAD cosine similarity of the retrieved pair (no verification)."""

from __future__ import annotations

import time

import numpy as np

from loopgnn_ros.learn.methods.runners import cliques_to_pairs, run_detector
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import SequenceData

__all__ = ["VladMethod"]


class VladMethod:
    """Rank the VLAD-retrieved pairs by their VLAD cosine similarity.

    Args:
        extractor: local features override (the ``extractor`` experiment), None = settings.
        name: row name, default ``vlad``.
    """

    verifies = False

    def __init__(self, *, extractor: str | None = None, name: str = "vlad") -> None:
        self.extractor = extractor
        self.name = name

    def run(self, data: SequenceData) -> PairScores:
        """Score the retrieved pairs of one sequence."""
        from loopgnn_ros.core.scoring import VladScorer

        ext = self.extractor or data.settings.extractor
        if data.settings.protocol == "online":
            return run_detector(data, VladScorer(), extractor=ext, mode="scores", desc=self.name)
        sim = data.similarity(ext)
        tic = time.perf_counter()
        pairs = cliques_to_pairs(
            data, data.vlad_neighbourhoods(ext), lambda q, c: np.clip(sim[q, c], 0.0, 1.0), self.name
        )
        pairs.seconds = time.perf_counter() - tic
        return pairs
