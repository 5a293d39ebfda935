"""What the pose graph reports: the outcome of a loop closure, its loop edges and its counters."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from loopgnn_ros.core.types import LoopClosure

__all__ = ["LoopEdge", "LoopForm", "LoopOutcome", "PoseGraphStats"]


class LoopOutcome(Enum):
    """What :meth:`~loopgnn_ros.core.posegraph.PoseGraph.add_loop` did with a loop closure."""

    ADDED = "added"  # inserted into the graph now
    PENDING = "pending"  # a keyframe is unknown: buffered (or dropped when no buffer is configured)
    DUPLICATE = "duplicate"  # the same (query, match) pair is already in the graph
    REDUNDANT = "redundant"  # the graph already joins its keyframes closely: kept in the file, not inserted


class LoopForm(Enum):
    """How a loop closure entered the graph; the store keeps it so that a rebuild repeats it."""

    AS_MEASURED = "as_measured"  # metric, triangulated or scale-free, as the closure and odometry give
    ROTATION_ONLY = "rotation_only"  # scale-free between (nearly) coincident cameras: rotation alone
    FAILED = "failed"  # its iSAM2 update raised: rolled back and never inserted again
    REDUNDANT = "redundant"  # its keyframes were already joined within ``loop_redundancy_hops`` factors


@dataclass(frozen=True)
class LoopEdge:
    """A loop closure in the graph: its measurement, how it entered and whether the guard accepts it."""

    closure: LoopClosure
    metric: bool  # inserted as a metric BetweenFactorPose3 (measured or triangulated scale)
    scale: float | None  # the triangulated distance when the scale came from triangulation
    active: bool  # currently in iSAM2 (False: rejected by the outlier guard, or failed)
    rotation_only: bool = False  # a scale-free loop between coincident cameras, inserted as rotation alone
    failed: bool = False  # its iSAM2 update raised: rolled back and left out for good


@dataclass
class PoseGraphStats:
    """Counters of a pose graph.

    Attributes:
        keyframes: keyframes added.
        loops: loop closures inserted (whatever the guard decides later).
        loops_metric: inserted loops with a metric scale (measured or triangulated).
        loops_triangulated: inserted loops whose scale came from triangulation.
        loops_rotation_only: scale-free loops between (nearly) coincident cameras, inserted as rotation alone.
        loops_rejected: inserted loops the outlier guard currently rejects (failed ones not included).
        loops_failed: loops left out for good because an iSAM2 update with them raised.
        loops_redundant: loops not inserted because the graph already joined their keyframes closely.
        isam_failures: iSAM2 updates that raised; each was rolled back by a rebuild of iSAM2.
        pending_dropped: loops dropped while waiting for their keyframes (buffer full or disabled).
        duplicates: keyframes and loops ignored because they were already in the graph.
        gnc_runs: GNC runs of the outlier guard.
        quick_rejections: new loops rejected without GNC (far outside a consistent, looped window).
        gnc_failures: GNC runs that failed (the loop set was kept).
        keyframes_merged: keyframes of a reduced graph settled into a mapped place (no variable of their own).
    """

    keyframes: int = 0
    loops: int = 0
    loops_metric: int = 0
    loops_triangulated: int = 0
    loops_rotation_only: int = 0
    loops_rejected: int = 0
    loops_failed: int = 0
    loops_redundant: int = 0
    isam_failures: int = 0
    pending_dropped: int = 0
    duplicates: int = 0
    gnc_runs: int = 0
    quick_rejections: int = 0
    gnc_failures: int = 0
    keyframes_merged: int = 0
