"""Outlier guard of the pose graph: chi² consistency check and GNC (truncated least squares) on the batch."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from scipy.stats import chi2

from loopgnn_ros.core.types import LoopClosure

__all__ = [
    "GNC_SLACK",
    "GuardedLoop",
    "classify_loops",
    "factor_keys",
    "guard_consistent",
    "inconsistent_factors",
    "inconsistent_keys",
    "inlier_threshold",
]

GNC_SLACK = 2.0  # factor on the inlier threshold for factors GNC has already accepted


@dataclass
class GuardedLoop:
    """A loop closure in the graph with its factors and the guard's state."""

    closure: LoopClosure
    factor: Any  # with the robust kernel: what iSAM2 optimises
    gaussian: Any  # the same measurement without kernel: what the guard tests
    metric: bool
    scale: float | None
    rotation_only: bool = False  # scale-free between (nearly) coincident cameras: the direction is dropped
    active: bool = False
    isam_index: int | None = None
    judged: bool = False  # a GNC run has classified it
    judged_error: float | None = None  # its error at the estimate GNC classified it at
    failed: bool = False  # its iSAM2 update raised: rolled back for good, in no graph and no GNC run


def factor_keys(factor: Any) -> list[int]:
    """Return the keys of a gtsam factor."""
    return [int(k) for k in factor.keys()]  # noqa: SIM118 (a gtsam KeyVector, not a dict)


@functools.lru_cache(maxsize=64)
def inlier_threshold(probability: float, dim: int) -> float:
    """Return the inlier cost threshold ``0.5 * chi2.ppf(p, dim)`` on ``0.5 * |whitened residual|²``."""
    return 0.5 * float(chi2.ppf(probability, dim))


def inconsistent_factors(
    base_factors: Sequence[Any], loops: Sequence[GuardedLoop], values: gtsam.Values, probability: float
) -> tuple[list[int], list[GuardedLoop]]:
    """Return the factors that contradict the guard's decision at ``values``: base positions and loops.

    A factor contradicts it when a prior, odometry or new loop factor lies outside its chi² inlier threshold,
    a loop GNC accepted outside twice that (GNC's own boundary has slack) or a rejected loop inside it.
    A loop GNC has judged contradicts it only once its error has moved past that of its judgement by the
    same factor two (an accepted loop twice as far out, a rejected one inside and at most half as far), so
    a loop whose window GNC keeps accepting as it is does not call GNC back at every keyframe.
    ``values`` holds every key of the factors.
    """
    bad_base = [
        i
        for i, factor in enumerate(base_factors)
        if factor.error(values) > GNC_SLACK * inlier_threshold(probability, int(factor.dim()))
    ]
    bad_loops: list[GuardedLoop] = []
    for loop in loops:
        error = loop.gaussian.error(values)
        threshold = inlier_threshold(probability, int(loop.gaussian.dim()))
        if _contradicts(loop, error, threshold):
            bad_loops.append(loop)
    return bad_base, bad_loops


def _contradicts(loop: GuardedLoop, error: float, threshold: float) -> bool:
    """Return True if a loop's error at the estimate contradicts the guard's decision on it."""
    judged = loop.judged_error if loop.judged else None
    if loop.active:
        if not loop.judged:
            return error > threshold
        return error > GNC_SLACK * max(threshold, judged if judged is not None else 0.0)
    if error > threshold:
        return False
    return judged is None or judged > threshold or error * GNC_SLACK < judged


def inconsistent_keys(
    base_factors: Sequence[Any], loops: Sequence[GuardedLoop], values: gtsam.Values, probability: float
) -> set[int]:
    """Return the keys of the factors :func:`inconsistent_factors` finds (empty: none)."""
    bad_base, bad_loops = inconsistent_factors(base_factors, loops, values, probability)
    keys = {k for i in bad_base for k in factor_keys(base_factors[i])}
    keys.update(k for loop in bad_loops for k in factor_keys(loop.gaussian))
    return keys


def guard_consistent(
    base_factors: Sequence[Any], loops: Sequence[GuardedLoop], values: gtsam.Values, probability: float
) -> bool:
    """Return True if the guard's decision is evidently right at ``values``, so GNC need not run."""
    return not inconsistent_keys(base_factors, loops, values, probability)


def classify_loops(
    base_factors: Sequence[Any], loops: Sequence[GuardedLoop], values: gtsam.Values, probability: float
) -> tuple[list[GuardedLoop], list[GuardedLoop]]:
    """Run GNC on the batch graph (prior and odometry as known inliers) and mark every loop judged.

    Returns:
        The loops to accept (inactive now, GNC weight >= 0.5) and to reject (active now, weight < 0.5).

    Raises:
        RuntimeError: if GNC cannot run (the loops are then left as they are).
    """
    graph = gtsam.NonlinearFactorGraph()
    for factor in base_factors:
        graph.add(factor)
    for loop in loops:
        graph.add(loop.gaussian)
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(list(range(len(base_factors))))
    optimizer = gtsam.GncLMOptimizer(graph, values, params)
    optimizer.setInlierCostThresholdsAtProbability(probability)
    optimizer.optimize()
    weights = np.asarray(optimizer.getWeights(), dtype=np.float64)
    for loop in loops:
        loop.judged = True
        loop.judged_error = float(loop.gaussian.error(values))
    loop_weights = weights[len(base_factors) :]
    add = [lp for lp, w in zip(loops, loop_weights, strict=True) if w >= 0.5 and not lp.active]
    remove = [lp for lp, w in zip(loops, loop_weights, strict=True) if w < 0.5 and lp.active]
    return add, remove
