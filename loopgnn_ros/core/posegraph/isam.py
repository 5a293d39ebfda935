"""iSAM2 of the pose graph: its updates, the outlier guard's sync, and the rollback of a failed update.

:class:`LoopSolver` holds the factors and runs every iSAM2 update. gtsam's ``ISAM2.update`` adds the new
factors and values before it eliminates, so an update that raises (an indeterminate system) leaves them
inside and every later update raises the same way. :func:`recover` builds a new iSAM2 instead: the prior
and odometry factors and the active loops, started at the last good estimate, without the loops the failed
update brought in (they are marked failed). Should that raise too (a loop already inside went bad at a new
linearisation point), the loops are put back one at a time on the odometry alone, which always has a
solution, and each loop whose update raises is marked failed as well.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import gtsam
import numpy as np

from loopgnn_ros.core.posegraph.config import PoseGraphConfig
from loopgnn_ros.core.posegraph.gnc import (
    GuardedLoop,
    classify_loops,
    factor_keys,
    inconsistent_factors,
    inlier_threshold,
)
from loopgnn_ros.core.posegraph.results import PoseGraphStats
from loopgnn_ros.core.posegraph.window import GraphIndex, border_prior, loop_keys

__all__ = ["LoopSolver", "new_isam", "rebuild", "recover"]

_LOG = logging.getLogger(__name__)

QUICK_REJECT_MARGIN = 10.0  # a new loop this many times outside its threshold is rejected without GNC


def new_isam(cfg: PoseGraphConfig) -> gtsam.ISAM2:
    """Return an empty iSAM2 with the configured relinearisation."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(cfg.relinearize_threshold)
    params.relinearizeSkip = cfg.relinearize_skip
    return gtsam.ISAM2(params)


def _graph(factors: Sequence[Any]) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for factor in factors:
        graph.add(factor)
    return graph


def rebuild(
    cfg: PoseGraphConfig, base_factors: Sequence[Any], loops: Sequence[GuardedLoop], start: gtsam.Values
) -> gtsam.ISAM2:
    """Return a new iSAM2 holding ``base_factors`` and ``loops`` (marked active, with their indices).

    ``start`` holds a value for every variable of ``base_factors``.

    Raises:
        RuntimeError: if gtsam cannot solve the system.
    """
    isam = new_isam(cfg)
    result = isam.update(_graph([*base_factors, *(loop.factor for loop in loops)]), start)
    indices = list(result.getNewFactorsIndices())[len(base_factors) :]
    for loop, index in zip(loops, indices, strict=True):
        loop.active = True
        loop.isam_index = int(index)
    return isam


def _fail(loop: GuardedLoop) -> None:
    loop.failed = True
    loop.active = False
    loop.isam_index = None


def recover(
    cfg: PoseGraphConfig,
    base_factors: Sequence[Any],
    loops: Sequence[GuardedLoop],
    start: gtsam.Values,
    suspects: Sequence[GuardedLoop],
) -> tuple[gtsam.ISAM2, list[GuardedLoop]]:
    """Return a new iSAM2 without the loops that make the system fail, and the loops newly marked failed.

    ``suspects`` are the loops the failed update brought in; the others keep their ``active`` state.

    Raises:
        RuntimeError: if even the prior and odometry factors alone cannot be solved (non-finite ``start``).
    """
    dropped = [loop for loop in suspects if not loop.failed]
    for loop in dropped:
        _fail(loop)
    keep = [loop for loop in loops if loop.active and not loop.failed]
    try:
        return rebuild(cfg, base_factors, keep, start), dropped
    except RuntimeError as exc:
        _LOG.warning("iSAM2 rebuild with %d loops failed (%s): adding them one at a time", len(keep), exc)
    isam = rebuild(cfg, base_factors, [], start)
    kept: list[GuardedLoop] = []
    for loop in keep:
        try:
            result = isam.update(_graph([loop.factor]), gtsam.Values())
        except RuntimeError:
            _fail(loop)
            dropped.append(loop)
            isam = rebuild(cfg, base_factors, kept, start)
            continue
        loop.isam_index = int(result.getNewFactorsIndices()[0])
        kept.append(loop)
    return isam, dropped


class LoopSolver:
    """iSAM2 over the prior, odometry and loop factors, synced with the outlier guard, rolled back on failure.

    Args:
        config: the pose graph's settings.
        stats: the graph's counters, updated in place (guard runs, failed updates, failed loops).
        on_failed: called with each loop left out for good after a failed update.

    Attributes:
        base_factors: prior and odometry factors, always inliers.
        loops: every loop closure inserted, in order (:meth:`add_loop` appends; :meth:`commit` inserts them).
    """

    def __init__(
        self, config: PoseGraphConfig, stats: PoseGraphStats, on_failed: Callable[[GuardedLoop], None]
    ) -> None:
        self.config = config
        self.stats = stats
        self._on_failed = on_failed
        self.isam = new_isam(config)
        self.base_factors: list[Any] = []
        self.loops: list[GuardedLoop] = []
        self._initial = gtsam.Values()  # every variable's value when it entered
        self._estimate: gtsam.Values | None = None
        self._known: gtsam.Values | None = None  # the last estimate computed: where a rollback starts
        self.index = GraphIndex()
        self._before: dict[int, gtsam.Pose3] = {}  # border estimates before the newest loops (local GNC)

    def add_variable(self, key: int, factor: Any, initial: gtsam.Pose3) -> None:
        """Add a keyframe's variable with its prior or odometry factor; a rollback keeps both."""
        self.base_factors.append(factor)
        tied = [k for k in factor_keys(factor) if k != key]
        self.index.add_variable(key, tied[0] if tied else None)
        self._initial.insert(key, initial)
        values = gtsam.Values()
        values.insert(key, initial)
        self._update(_graph([factor]), values)

    def values(self) -> gtsam.Values:
        """Return the current estimate of every variable."""
        if self._estimate is None:
            self._estimate = self._known = self.isam.calculateEstimate()
        return self._estimate

    def pose(self, key: int) -> gtsam.Pose3:
        """Return the current estimate of one variable (without computing the others)."""
        if self._estimate is not None:
            return self._estimate.atPose3(key)
        return self.isam.calculateEstimatePose3(key)

    def add_loop(self, loop: GuardedLoop) -> None:
        """Record a new loop (:meth:`commit` inserts it)."""
        self.loops.append(loop)
        self.index.add_loop(loop)

    def values_at(self, keys: set[int]) -> gtsam.Values:
        """Return the current estimate of the given variables only."""
        out = gtsam.Values()
        for key in keys:
            out.insert(key, self.pose(key))
        return out

    def live_loops(self) -> list[GuardedLoop]:
        """Return the loops that have not failed (active or rejected by the guard)."""
        return [loop for loop in self.loops if not loop.failed]

    def commit(self, loops: Sequence[GuardedLoop]) -> None:
        """Insert new loops into iSAM2 in one update, refine, and run the outlier guard on their window."""
        loops = [loop for loop in loops if not loop.failed]
        if not loops:
            return
        guarded = self.config.outlier_guard == "gnc"
        width = self.config.guard_window
        ends = [k for loop in loops for k in loop_keys(loop)]
        region = self.index.window(ends, width) if guarded else set()
        # the border's estimate before the new loops pull on it: where a local GNC run anchors the window
        self._before = {key: self.pose(key) for key in self.index.border(region)}
        self._activate(loops, [])
        self._refine(loops)
        if not guarded:
            return
        bad_base, bad_loops = self._inconsistent(region)
        if not bad_base and bad_loops and self._reject_alone(loops, bad_loops):
            return
        bad = {k for i in bad_base for k in factor_keys(self.base_factors[i])}
        bad.update(k for loop in bad_loops for k in loop_keys(loop))
        if bad:
            self._run_gnc(region | self.index.window(bad, width))
            self._refine()

    def _reject_alone(self, new: Sequence[GuardedLoop], bad: Sequence[GuardedLoop]) -> bool:
        """Reject new loops without GNC when they alone contradict an otherwise consistent window.

        Applies when every inconsistent factor is one of the new loops, outside ``QUICK_REJECT_MARGIN``
        times its threshold (far off, not a drift correction the kernel holds back), and the graph had
        loops at both of its ends before: a stiff neighbourhood that disagrees with the loop, not the loop
        correcting a drift of the odometry. Returns True if it rejected them.
        """
        fresh = {id(loop) for loop in new}
        if not all(id(loop) in fresh and loop.active for loop in bad):
            return False
        probability = self.config.gnc_inlier_probability
        values = self.values_at({k for loop in bad for k in loop_keys(loop)})
        errors = [float(loop.gaussian.error(values)) for loop in bad]
        for loop, error in zip(bad, errors, strict=True):
            threshold = inlier_threshold(probability, int(loop.gaussian.dim()))
            if error <= QUICK_REJECT_MARGIN * threshold:
                return False
            if not all(self.index.looped_before(k, fresh) for k in loop_keys(loop)):
                return False
        for loop, error in zip(bad, errors, strict=True):
            loop.judged = True
            loop.judged_error = error
        self.stats.quick_rejections += len(bad)
        self._activate([], bad)
        self._refine()
        self.stats.loops_rejected = sum(1 for lp in self.live_loops() if not lp.active)
        return True

    def _activate(self, add: Sequence[GuardedLoop], remove: Sequence[GuardedLoop]) -> None:
        removed = [int(loop.isam_index) for loop in remove if loop.isam_index is not None]
        for loop in remove:
            loop.active = False
            loop.isam_index = None
        result = self._update(_graph([loop.factor for loop in add]), gtsam.Values(), removed, add)
        if result is None:
            return  # rolled back: ``add`` failed
        for loop, index in zip(add, result.getNewFactorsIndices(), strict=True):
            loop.active = True
            loop.isam_index = int(index)

    def _refine(self, suspects: Sequence[GuardedLoop] = ()) -> None:
        for _ in range(self.config.extra_isam2_updates):
            self._update(suspects=suspects)

    def _update(
        self,
        graph: gtsam.NonlinearFactorGraph | None = None,
        values: gtsam.Values | None = None,
        removed: Sequence[int] = (),
        suspects: Sequence[GuardedLoop] = (),
    ) -> Any:
        """Run one iSAM2 update and return its result; if it raises, roll back and return None.

        The rollback rebuilds iSAM2 without ``suspects`` (the loops this update or its refinement brings in).
        """
        self._estimate = None
        try:
            if graph is None:
                return self.isam.update()
            return self.isam.update(graph, gtsam.Values() if values is None else values, list(removed))
        except RuntimeError as exc:
            self.stats.isam_failures += 1
            self.isam, dropped = recover(self.config, self.base_factors, self.loops, self._start(), suspects)
            for loop in dropped:
                self._on_failed(loop)
            self.stats.loops_failed += len(dropped)
            self.stats.loops_rejected = sum(1 for lp in self.live_loops() if not lp.active)
            _LOG.warning(
                "iSAM2 update failed (%s): rebuilt from the graph's factors, %d loop closures left out (%s)",
                " ".join(str(exc).split()) or type(exc).__name__,
                len(dropped),
                ", ".join(f"{lp.closure.query_id}->{lp.closure.match_id}" for lp in dropped) or "none",
            )
            return None

    def _start(self) -> gtsam.Values:
        """Return a value for every variable: the last estimate, else the value it entered with."""
        start, known = gtsam.Values(), self._known
        keys = self._initial.keys()  # a gtsam.Values is not iterable
        for key in keys:
            pose = known.atPose3(key) if known is not None and known.exists(key) else None
            if pose is None or not np.all(np.isfinite(pose.matrix())):
                pose = self._initial.atPose3(key)
            start.insert(key, pose)
        return start

    def _inconsistent(self, positions: set[int]) -> tuple[list[int], list[GuardedLoop]]:
        """Return the factors at ``positions`` that contradict the guard's decision now.

        Returns:
            The positions in :attr:`base_factors` and the loops of the contradicting factors.
        """
        ordered = sorted(positions)
        base = [self.base_factors[p] for p in ordered]
        loops = [loop for loop in self.index.loops_touching(positions) if not loop.failed]
        keys = {k for factor in base for k in factor_keys(factor)}
        keys.update(k for loop in loops for k in loop_keys(loop))
        probability = self.config.gnc_inlier_probability
        bad_base, bad_loops = inconsistent_factors(base, loops, self.values_at(keys), probability)
        return [ordered[i] for i in bad_base], bad_loops

    def _anchor(self, key: int) -> Any:
        """Return a prior holding a border variable of a window at its estimate, with its marginal."""
        try:
            covariance = np.asarray(self.isam.marginalCovariance(key), dtype=np.float64)
        except RuntimeError:
            covariance = None
        before = self._before.get(key)
        return border_prior(key, self.pose(key) if before is None else before, covariance)

    def _run_gnc(self, positions: set[int]) -> None:
        """Classify the loops inside a window with GNC on its local problem and sync iSAM2 with it."""
        problem = self.index.local_problem(positions, self.base_factors, self._anchor)
        if not problem.loops:
            return
        try:
            probability = self.config.gnc_inlier_probability
            values = self.values_at(problem.keys)
            add, remove = classify_loops(problem.base_factors, problem.loops, values, probability)
        except RuntimeError as exc:  # keep the current decision when GNC cannot run
            self.stats.gnc_failures += 1
            _LOG.warning("GNC failed (%s): keeping the current loop set", exc)
            return
        self.stats.gnc_runs += 1
        if add or remove:
            _LOG.info("outlier guard: %d loops accepted, %d rejected", len(add), len(remove))
            self._activate(add, remove)
        self.stats.loops_rejected = sum(1 for lp in self.live_loops() if not lp.active)
