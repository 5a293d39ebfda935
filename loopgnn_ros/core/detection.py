"""What the detector reports for one keyframe: its candidates and outcome (:class:`DetectionResult`)."""

from __future__ import annotations

from dataclasses import dataclass

from loopgnn_ros.core.types import LoopClosure

__all__ = ["Candidate", "DetectionResult"]


@dataclass(frozen=True)
class Candidate:
    """One retrieved keyframe, its score and (when verified) the verification outcome.

    ``accepted`` is the loop rule's decision (a published closure, before ``max_closures``); ``rank`` is
    the verified pair's rank score (:meth:`LoopRule.rank`; 0 when rejected or not verified).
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
