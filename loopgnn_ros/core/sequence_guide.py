"""Sequence-guided verification: a revisit goes on, so verify the neighbours of a loop just confirmed.

A vehicle that revisits a place drives through it, so a loop ``(q, m)`` confirmed by RANSAC is usually
followed by loops ``(q + 1, m ± 1)``, ``(q + 2, m ± 2)`` ... Those later views are often turned by a
few tens of degrees (the loop definition allows 30°), which lowers their VLAD similarity and their
clique score below the verification threshold. :class:`SequenceGuide` remembers the loops accepted for
the last ``depth`` keyframes with a strong inlier ratio and suggests verifying a new candidate whose match
lies within ``width`` keyframe ids of one of them, whatever its score. This is the temporal consistency
check of DBoW2-style loop detectors turned into a verification budget rule: it only decides *which* pairs
are verified, never accepts a pair without RANSAC, and uses the past only, so the live detector and the
offline evaluation share it.

The same context ranks what is not verified: the neighbours ``m ± d`` of a match RANSAC confirmed
strongly for the keyframe itself lie a few metres from it along the map, so a candidate among them is
most likely a loop too. :func:`neighbour_ranks` ranks such an unverified candidate just below its
confirmed neighbour (``rank_step`` per id apart, within ``rank_width`` ids). Only the ranking of the
pairs changes (AP); nothing unverified becomes a loop closure.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.settings import setting, validate

__all__ = ["SequenceGuide", "SequenceGuideConfig", "neighbour_ranks"]


@dataclass(frozen=True)
class SequenceGuideConfig:
    """Which confirmed loops guide verification of the following keyframes.

    The defaults were chosen, with the loop rule's (:class:`~loopgnn_ros.core.loop_rule.LoopRule`), on
    three synthetic validation worlds (not the test ones): the most AP for loopgnn-ransac on the worst
    of them with at least 5x fewer pairs verified than xfeat-ransac.

    Attributes:
        depth: accepted loops of the last ``depth`` keyframe ids guide a new keyframe (0 = off).
        width: a candidate is suggested if its id is within ``width`` of such a loop's match id.
        min_inlier_ratio: only loops accepted with at least this inlier ratio guide (and rank their
            neighbours).
        rank_width: an unverified candidate within this many ids of a match RANSAC confirmed for the same
            keyframe (at ``min_inlier_ratio``) ranks just below it (:func:`neighbour_ranks`; 0 = off).
        rank_step: ... by this much per id apart.
    """

    depth: int = setting(
        2, "loops accepted for the last this many keyframes guide verification (0 = off)", low=0, high=100000
    )
    width: int = setting(
        2,
        "verify candidates within this many ids of a guiding loop's match, whatever their score",
        low=0,
        high=100000,
    )
    min_inlier_ratio: float = setting(0.85, "inlier ratio a loop needs to guide", low=0.0, high=1.0)
    rank_width: int = setting(
        5,
        "rank an unverified candidate within this many ids of a match confirmed for the same keyframe "
        "just below it (0 = off)",
        low=0,
        high=100000,
    )
    rank_step: float = setting(
        0.05,
        "... lower by this per id apart (the rank of an accepted pair is 1 + its score)",
        low=0.0,
        high=1.0,
    )

    def __post_init__(self) -> None:
        if self.depth < 0 or self.width < 0:  # the wording the evaluate CLI reports; then the ranges
            raise ValueError(f"depth and width must be >= 0, got {self.depth} and {self.width}")
        validate(self)

    @property
    def enabled(self) -> bool:
        """Whether the guide suggests anything."""
        return self.depth > 0


class SequenceGuide:
    """Remembers strongly accepted loops of recent keyframes; suggests their neighbours for verification.

    Feed it in keyframe order: :meth:`suggests` for the candidates of keyframe ``q``, then :meth:`observe`
    each verification outcome of ``q``. Only loops of earlier keyframes (``q - depth <= q' < q``) guide
    ``q``, so the order of candidates within one keyframe does not matter.
    """

    def __init__(self, config: SequenceGuideConfig | None = None) -> None:
        self.config = config or SequenceGuideConfig()
        self._loops: deque[tuple[int, int]] = deque()
        self.suggested = 0

    def _forget(self, query_id: int) -> None:
        while self._loops and self._loops[0][0] < query_id - self.config.depth:
            self._loops.popleft()

    def suggests(self, query_id: int, match_id: int) -> bool:
        """Return whether ``(query_id, match_id)`` continues a loop confirmed for a recent keyframe."""
        if not self.config.enabled:
            return False
        self._forget(query_id)
        width = self.config.width
        for q, m in self._loops:
            if q < query_id and abs(match_id - m) <= width:
                self.suggested += 1
                return True
        return False

    def observe(self, query_id: int, match_id: int, accepted: bool, inlier_ratio: float) -> None:
        """Record one verification outcome of ``query_id`` (ids must not go back in time)."""
        if self._loops and query_id < self._loops[-1][0]:
            raise ValueError(f"query id {query_id} is older than the last observed {self._loops[-1][0]}")
        if self.config.enabled and accepted and inlier_ratio >= self.config.min_inlier_ratio:
            self._loops.append((int(query_id), int(match_id)))
            self._forget(query_id)


def neighbour_ranks(
    config: SequenceGuideConfig,
    *,
    match_ids: npt.ArrayLike,
    ranks: npt.ArrayLike,
    verified: npt.ArrayLike,
    inlier_ratios: npt.ArrayLike,
    confirmed: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Return one keyframe's candidate ranks, each unverified one near a strong loop of it ranked below it.

    A candidate ``m'`` that was not verified, within ``1 <= |m' - m| <= rank_width`` ids of a match
    ``m`` RANSAC confirmed for the same keyframe with an inlier ratio of at least ``min_inlier_ratio``,
    ranks ``rank(m) - rank_step * |m' - m|`` (the best such ``m``), never below its own rank.

    Args:
        config: ``rank_width``, ``rank_step`` and ``min_inlier_ratio``.
        match_ids: ``[K]`` the keyframe's candidate ids.
        ranks: ``[K]`` their ranks: :meth:`LoopRule.rank` if verified, else the clique score.
        verified: ``[K]`` which were verified.
        inlier_ratios: ``[K]`` RANSAC inlier ratios of the verified ones.
        confirmed: ``[K]`` which RANSAC confirmed (:meth:`LoopRule.confirms`).
    """
    out = np.asarray(ranks, dtype=np.float64).copy()
    verified_mask = np.asarray(verified, dtype=bool)
    strong = (
        verified_mask
        & np.asarray(confirmed, dtype=bool)
        & (np.asarray(inlier_ratios, dtype=np.float64) >= config.min_inlier_ratio)
    )
    todo = ~verified_mask
    if config.rank_width <= 0 or not strong.any() or not todo.any():
        return out
    ids = np.asarray(match_ids, dtype=np.int64)
    gap = np.abs(ids[todo, None] - ids[None, strong])  # [unverified, strong]
    lifted = np.where(
        (gap >= 1) & (gap <= config.rank_width), out[None, strong] - config.rank_step * gap, -np.inf
    )
    out[todo] = np.maximum(out[todo], lifted.max(axis=1))
    return out
