"""What the detector reports for one keyframe: candidates, outcome and a closure's covariance."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.sequence_guide import SequenceGuideConfig, neighbour_ranks
from loopgnn_ros.core.types import LoopClosure

__all__ = ["Candidate", "DetectionResult", "cap_closures", "closure_covariance", "rank_neighbours"]


@dataclass(frozen=True)
class Candidate:
    """One retrieved keyframe, its score and (when verified) the verification outcome.

    ``accepted`` is the loop rule's decision (a published closure, before ``max_closures``); ``rank`` is
    the pair's rank score: :meth:`LoopRule.rank` if verified (0 when rejected), else its clique score,
    or just below a strong loop of the same keyframe next to it (:func:`rank_neighbours`).
    """

    match_id: int
    similarity: float
    score: float
    verified: bool
    inlier_ratio: float
    accepted: bool
    rank: float = 0.0


@dataclass(frozen=True)
class DetectionResult:
    """What one keyframe produced: every retrieved candidate, the accepted closures, stage timings."""

    keyframe_id: int
    candidates: list[Candidate]
    closures: list[LoopClosure]
    timings_ms: dict[str, float]


def closure_covariance(inliers: int) -> npt.NDArray[np.float64]:
    """Return a 6x6 covariance (x y z roll pitch yaw) of a verified loop that shrinks with inliers.

    The translation block is the variance of the unit translation direction (poorly constrained over
    short baselines, hence loose). With 100 inliers the standard deviations are 0.3 (direction) and
    0.1 rad (rotation); they scale with ``1/sqrt(n)``.
    """
    n = max(int(inliers), 1)
    sigma_dir = 3.0 / np.sqrt(n)
    sigma_rot = 1.0 / np.sqrt(n)
    return np.diag([sigma_dir**2] * 3 + [sigma_rot**2] * 3).astype(np.float64)


def rank_neighbours(
    config: SequenceGuideConfig, candidates: list[Candidate], confirmed: Sequence[bool]
) -> list[Candidate]:
    """Return one keyframe's candidates ranked by :func:`~loopgnn_ros.core.sequence_guide.neighbour_ranks`.

    ``confirmed[i]``: RANSAC confirmed ``candidates[i]`` (:meth:`LoopRule.confirms`).
    """
    if config.rank_width <= 0 or not any(confirmed):
        return candidates
    ranks = neighbour_ranks(
        config,
        match_ids=[c.match_id for c in candidates],
        ranks=[c.rank for c in candidates],
        verified=[c.verified for c in candidates],
        inlier_ratios=[c.inlier_ratio for c in candidates],
        confirmed=confirmed,
    )
    return [c if c.rank == r else replace(c, rank=float(r)) for c, r in zip(candidates, ranks, strict=True)]


def cap_closures(
    candidates: list[Candidate], closures: list[LoopClosure], max_closures: int
) -> tuple[list[Candidate], list[LoopClosure]]:
    """Keep a keyframe's ``max_closures`` closures with the most inliers (0 = all); unaccept the others."""
    if max_closures <= 0 or len(closures) <= max_closures:
        return candidates, closures
    closures = sorted(closures, key=lambda c: -c.inliers)[:max_closures]
    kept = {c.match_id for c in closures}
    return [
        c if c.match_id in kept or not c.accepted else replace(c, accepted=False) for c in candidates
    ], closures
