"""What the detector reports for one keyframe: candidates, outcome and a closure's covariance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import LoopClosure

__all__ = ["Candidate", "DetectionResult", "closure_covariance"]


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
