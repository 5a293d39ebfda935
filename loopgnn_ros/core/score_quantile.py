"""A running upper quantile of the clique scores a detector has seen: the paper's top 0.5 %, made causal.

The paper verifies the top 0.5 % of all scored pairs of a sequence, which only an offline run can know.
:class:`ScoreQuantile` keeps a fixed histogram of every score seen so far (constant memory and cost however
large the map grows) and answers the score above which a given fraction of them lies, so a live detector can
verify "the best fraction of what it has seen" on a world whose scores run low as well as on one where they
run high.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["ScoreQuantile"]


class ScoreQuantile:
    """Histogram of clique scores in ``[0, 1]`` with an upper-quantile query.

    Args:
        bins: histogram resolution (scores are clipped into ``[0, 1]``).
        min_count: fewer scores than this seen -> :meth:`threshold` returns ``inf`` (no quantile yet).
    """

    def __init__(self, bins: int = 1000, min_count: int = 200) -> None:
        if bins < 2 or min_count < 1:
            raise ValueError("ScoreQuantile needs bins >= 2 and min_count >= 1")
        self.bins = bins
        self.min_count = min_count
        self.counts = np.zeros(bins, dtype=np.int64)

    @property
    def count(self) -> int:
        """Return how many scores have been added."""
        return int(self.counts.sum())

    def add(self, scores: npt.ArrayLike) -> None:
        """Add scores (any shape; NaN are ignored)."""
        values = np.asarray(scores, dtype=np.float64).ravel()
        values = values[np.isfinite(values)]
        if values.size == 0:
            return
        index = np.clip((values * self.bins).astype(np.int64), 0, self.bins - 1)
        self.counts += np.bincount(index, minlength=self.bins)

    def threshold(self, top_fraction: float) -> float:
        """Return the lower edge of the bin holding the ``top_fraction`` upper quantile.

        At least ``top_fraction`` of the scores seen lie at or above the returned value (bin resolution
        errs towards verifying more). ``inf`` while fewer than ``min_count`` scores were seen or when
        ``top_fraction <= 0``.
        """
        total = self.count
        if top_fraction <= 0 or total < self.min_count:
            return float("inf")
        wanted = max(1.0, top_fraction * total)
        above = np.cumsum(self.counts[::-1])  # above[i] = scores in the top i + 1 bins
        top_bins = int(np.searchsorted(above, wanted)) + 1
        return (self.bins - min(top_bins, self.bins)) / self.bins
