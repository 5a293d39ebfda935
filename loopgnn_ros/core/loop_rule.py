"""The loop rule: which candidates RANSAC verifies, how a verified pair scores, which pairs become loops.

One copy, shared by the detector node and ``loopgnn evaluate``. Per keyframe the candidates are visited
best clique score first; those scoring at least ``score_threshold`` (or within the best
``score_quantile`` of every score seen so far), and those continuing a loop just
confirmed (:mod:`loopgnn_ros.core.sequence_guide`), are verified, at most ``max_verifications`` of them.
A verified pair ranks by :func:`verified_rank` (``verified_score``: the paper's inlier ratio, the clique
score, or their weighted mean), above every unverified pair; it becomes a loop closure when RANSAC
accepted it, its rotation is within ``max_rotation_deg`` and its verified score reaches
``min_verified_score``.

The online protocol of ``loopgnn evaluate`` runs the detector itself, so it applies this rule verbatim;
the paper protocol picks the pairs to verify from the whole sequence (the paper's top 0.5 %, then, within
a budget, higher scores and followed loops: ``GnnRansacMethod``) and then scores and accepts them with the
same :meth:`LoopRule.rank` and :meth:`LoopRule.accepts`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import rotation_angle_deg

if TYPE_CHECKING:
    from loopgnn_ros.core.verify import Verification

__all__ = ["FUSED_GNN_WEIGHT", "VERIFIED_SCORES", "LoopRule", "verified_rank"]

#: how a verified pair ranks: ``inlier-ratio`` (the paper's: 1 + inlier ratio), ``clique`` (RANSAC only
#: gates, the clique score orders the accepted pairs: 1 + score) or ``fused`` (1 + their weighted mean,
#: ``(1 - gnn_weight) * inlier ratio + gnn_weight * score``)
VERIFIED_SCORES = ("inlier-ratio", "clique", "fused")

#: weight of the clique score in the ``fused`` verified score (chosen on the validation worlds, README
#: "The loop rule"); 0.5 is their plain mean, 0 the paper's inlier ratio
FUSED_GNN_WEIGHT = 0.1


def verified_rank(
    score: float,
    accepted: bool,
    inlier_ratio: float,
    rule: str = "inlier-ratio",
    gnn_weight: float = FUSED_GNN_WEIGHT,
) -> float:
    """Return the rank score of a verified pair: 0 if rejected, else 1 + inlier ratio, score or their fusion.

    Accepted pairs rank above every unverified one (clique scores lie in ``[0, 1]``), rejected ones below.

    Raises:
        ValueError: if ``rule`` is not one of :data:`VERIFIED_SCORES`.
    """
    if rule not in VERIFIED_SCORES:
        raise ValueError(f"unknown verified score {rule!r}: choose one of {', '.join(VERIFIED_SCORES)}")
    if not accepted:
        return 0.0
    clique = min(max(float(score), 0.0), 1.0)
    if rule == "inlier-ratio":
        return 1.0 + float(inlier_ratio)
    if rule == "clique":
        return 1.0 + clique
    return 1.0 + (1.0 - gnn_weight) * float(inlier_ratio) + gnn_weight * clique


@dataclass(frozen=True)
class LoopRule:
    """Select, score and accept the verified candidates of one keyframe (see the module docstring).

    The defaults were chosen on three synthetic validation worlds (``--split val``: seed 0 at aliasing
    ``none`` and ``heavy``, seed 1 at ``none``; README "The loop rule"), never on a test world: the most
    AP on the worst of them with at least 5x fewer pairs verified than xfeat-ransac and an MR above
    xfeat-ransac's on the heavy one, and the lowest accept threshold at which the closures published on
    the alias-free worlds are all true (on the heavy one all but 3 near-misses 4-6 m apart).

    Attributes:
        score_threshold: candidates scoring at least this are verified, best first ...
        max_verifications: ... at most this many per keyframe, followed loops included (0 = no limit).
        verified_score: how a verified pair ranks (:data:`VERIFIED_SCORES`).
        gnn_weight: weight of the clique score in the ``fused`` verified score.
        min_verified_score: a RANSAC-accepted pair becomes a loop only if its verified score (the rank
            minus 1: inlier ratio, clique score or their fusion) is at least this.
        max_rotation_deg: reject loops whose estimated rotation exceeds this (0 = no limit).
        score_quantile: also verify candidates among the best ``score_quantile`` fraction of every clique
            score the detector has seen so far (the paper's top 0.5 %, made causal by
            :class:`~loopgnn_ros.core.score_quantile.ScoreQuantile`; 0 = off).
        stop_after_accepted: stop verifying a keyframe's selected candidates, in their order, once this
            many became loop closures (:meth:`accepts`); the rest stay unverified (0 = verify them all).
    """

    score_threshold: float = 0.9
    max_verifications: int = 10
    verified_score: str = "fused"
    gnn_weight: float = FUSED_GNN_WEIGHT
    min_verified_score: float = 0.88
    max_rotation_deg: float = 0.0
    score_quantile: float = 0.0
    stop_after_accepted: int = 4

    def __post_init__(self) -> None:
        if self.verified_score not in VERIFIED_SCORES:
            raise ValueError(
                f"verified_score must be one of {', '.join(VERIFIED_SCORES)}, not {self.verified_score!r}"
            )
        if min(self.max_verifications, self.stop_after_accepted) < 0:
            raise ValueError("max_verifications and stop_after_accepted must be >= 0")
        if self.min_verified_score < 0 or self.max_rotation_deg < 0:
            raise ValueError("min_verified_score and max_rotation_deg must be >= 0")
        if not 0.0 <= self.gnn_weight <= 1.0:
            raise ValueError(f"gnn_weight must lie in [0, 1], not {self.gnn_weight}")
        if not 0.0 <= self.score_quantile < 1.0:
            raise ValueError(f"score_quantile must lie in [0, 1), not {self.score_quantile}")

    def order(self, scores: npt.NDArray[np.float32], similarities: npt.NDArray[np.float32]) -> list[int]:
        """Return the candidate indices best first: clique score, then VLAD similarity."""
        return sorted(range(len(scores)), key=lambda k: (-float(scores[k]), -float(similarities[k])))

    def select(
        self,
        scores: npt.NDArray[np.float32],
        similarities: npt.NDArray[np.float32],
        continues_loop: Callable[[int], bool],
        quantile_floor: float = float("inf"),
    ) -> tuple[list[int], list[int]]:
        """Return ``(order, to_verify)``: every candidate best first, and those to verify, in that order.

        Args:
            scores: ``[K]`` clique scores.
            similarities: ``[K]`` VLAD similarities (tie-break).
            continues_loop: candidate index -> whether it continues a loop confirmed for a recent
                keyframe (the sequence guide); asked only of candidates the score alone does not pick.
            quantile_floor: the running score quantile (``ScoreQuantile.threshold(score_quantile)``);
                candidates at or above it are verified even below ``score_threshold``.
        """
        order = self.order(scores, similarities)
        threshold = min(self.score_threshold, quantile_floor)
        budget = self.max_verifications if self.max_verifications > 0 else len(order)
        chosen: list[int] = []
        for k in order:
            if len(chosen) >= budget:
                break
            if float(scores[k]) >= threshold or continues_loop(k):
                chosen.append(k)
        return order, chosen

    def rank(self, score: float, accepted: bool, inlier_ratio: float) -> float:
        """Return the rank score of a verified pair (:func:`verified_rank` with this rule)."""
        return verified_rank(score, accepted, inlier_ratio, self.verified_score, self.gnn_weight)

    def confirms(self, accepted: bool, T_query_match: npt.NDArray[np.float64] | None) -> bool:
        """Return whether RANSAC confirmed the pair's geometry: accepted, pose recovered, rotation in range.

        Confirmed loops guide verification of the next keyframes (the sequence guide) whether or not
        :meth:`accepts` publishes them.
        """
        if not accepted or T_query_match is None:
            return False
        return self.max_rotation_deg <= 0 or rotation_angle_deg(T_query_match) <= self.max_rotation_deg

    def accepts(
        self,
        score: float,
        accepted: bool,
        inlier_ratio: float,
        T_query_match: npt.NDArray[np.float64] | None,
    ) -> bool:
        """Return whether a verified pair becomes a loop closure (what the node publishes).

        RANSAC confirmed it (:meth:`confirms`) and its verified score (:meth:`rank` minus 1) is at least
        ``min_verified_score``.
        """
        if not self.confirms(accepted, T_query_match):
            return False
        return self.rank(score, accepted, inlier_ratio) - 1.0 >= self.min_verified_score - 1e-12

    def verify_in_order(
        self,
        selected: Sequence[int],
        scores: npt.NDArray[np.float32],
        verify: Callable[[list[int]], list[Verification]],
        batch: int = 1,
    ) -> dict[int, Verification]:
        """Verify the ``selected`` candidates (indices into ``scores``) in order; return index -> outcome.

        With ``stop_after_accepted`` the candidates go to ``verify`` ``batch`` at a time (the verification
        threads) and verification stops at the candidate that makes ``stop_after_accepted`` loop closures;
        outcomes verified after it in the same batch are dropped, so the result does not depend on
        ``batch``. Without it every candidate goes to ``verify`` at once.
        """
        todo = list(selected)
        if self.stop_after_accepted <= 0:
            return dict(zip(todo, verify(todo), strict=True))
        outcomes: dict[int, Verification] = {}
        accepted = 0
        step = max(1, batch)
        for start in range(0, len(todo), step):
            part = todo[start : start + step]
            for k, result in zip(part, verify(part), strict=True):
                outcomes[k] = result
                if self.accepts(float(scores[k]), result.accepted, result.inlier_ratio, result.T_query_match):
                    accepted += 1
                    if accepted >= self.stop_after_accepted:
                        return outcomes
        return outcomes
