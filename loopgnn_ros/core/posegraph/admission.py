"""How loop closures enter the pose graph: their measured form, redundancy, anchors, and settling keyframes.

:class:`LoopAdmission` is the part of :class:`~loopgnn_ros.core.posegraph.PoseGraph` that turns a closure
into a factor: metric (measured or triangulated, :mod:`.scale`), scale-free, or rotation alone between
coincident cameras; left out when the graph already joins its keyframes (``loop_redundancy_hops``); in a
reduced graph (:mod:`.reduction`) put on the keyframes' anchors, and used to settle the newest keyframe into
a mapped place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import gtsam
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import invert
from loopgnn_ros.core.posegraph.config import PoseGraphConfig
from loopgnn_ros.core.posegraph.gnc import GuardedLoop, inlier_threshold
from loopgnn_ros.core.posegraph.noise import (
    MIN_DIRECTION_BASELINE,
    between_factors,
    loop_covariance,
    loop_factors,
)
from loopgnn_ros.core.posegraph.noise import key as _key
from loopgnn_ros.core.posegraph.noise import pose3 as _pose3
from loopgnn_ros.core.posegraph.reduction import Attachment, GraphReduction, fuse, merge_attachment
from loopgnn_ros.core.posegraph.results import LoopForm, LoopOutcome, PoseGraphStats
from loopgnn_ros.core.posegraph.scale import best_triangulation, metric_loop
from loopgnn_ros.core.posegraph.sessions import SessionBook
from loopgnn_ros.core.types import Keyframe, LoopClosure

if TYPE_CHECKING:
    from collections.abc import Sequence

    from loopgnn_ros.core.posegraph.isam import LoopSolver
    from loopgnn_ros.core.posegraph.store import PoseGraphStore

__all__ = ["LoopAdmission"]

FloatArray = npt.NDArray[np.float64]


@dataclass
class _Node:
    keyframe: Keyframe
    camera_odom: FloatArray  # T_odom_camera from the odometry pose
    loops: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class _Measured:
    """A loop as it would enter the graph: metric (measured or triangulated), scale-free or rotation alone."""

    T: FloatArray
    metric: bool
    scale: float | None
    trans_cov: FloatArray
    form: LoopForm
    rotation_only: bool


@dataclass(frozen=True)
class _Localisation:
    """A loop of an unsettled keyframe that could settle it into a mapped place (reduced graph)."""

    match_id: int
    T: FloatArray  # T_query_match
    covariance: FloatArray  # of the loop measurement
    loop: GuardedLoop | None  # inserted: it counts while the guard accepts it
    ratio: float  # error over its inlier threshold, when not inserted (checked at its arrival)


class LoopAdmission:
    """How loops enter the pose graph (a mixin: :class:`~.graph.PoseGraph` holds the state)."""

    config: PoseGraphConfig
    stats: PoseGraphStats
    sessions: SessionBook
    _solver: LoopSolver
    _store: PoseGraphStore | None
    _nodes: dict[int, _Node]
    _records: list[Keyframe | LoopClosure]
    _forms: dict[tuple[int, int], LoopForm]
    _loop_pairs: set[tuple[int, int]]
    _by_query: dict[int, list[tuple[int, LoopClosure]]]
    _loop_seq: int
    _reduction: GraphReduction | None
    _localisations: list[_Localisation]

    def _admit(self, closure: LoopClosure, batch: list[GuardedLoop]) -> LoopOutcome:
        """Append a ready loop's factor to ``batch``, or record it as redundant; return the outcome."""
        q, m = int(closure.query_id), int(closure.match_id)
        red = self._reduction
        if red is not None and not (red.is_variable(q) and red.is_variable(m)):
            return self._admit_between_anchors(closure, batch)
        if not self._redundant(closure, batch):
            batch.append(self._new_loop(closure, self._measure(closure)))
            return LoopOutcome.ADDED
        return self._left_out(closure)

    def _left_out(self, closure: LoopClosure) -> LoopOutcome:
        """Record a loop kept in the file but not inserted (its form ``REDUNDANT``, repeated on rebuilds)."""
        q, m = int(closure.query_id), int(closure.match_id)
        if self._reduction is not None:  # its scale may still triangulate a neighbour's
            self._index_for_triangulation(closure)
        self._forms[q, m] = LoopForm.REDUNDANT
        self._loop_pairs.add((q, m))
        self._records.append(closure)
        self.stats.loops_redundant += 1
        if self._store is not None:
            self._store.append_loop(closure, LoopForm.REDUNDANT)
        return LoopOutcome.REDUNDANT

    def _redundant(self, closure: LoopClosure, batch: Sequence[GuardedLoop]) -> bool:
        """Return True if the graph already joins the loop's keyframes within ``loop_redundancy_hops``.

        The path may use odometry and the loops the guard accepts or the batch brings in; a stored form
        repeats the decision of the run that wrote it, unless this graph leaves nothing out (a file thinned
        by another run, opened with ``loop_redundancy_hops`` 0 and no reduction, gets every loop). In a
        reduced graph the path joins the anchors.
        """
        q, m = int(closure.query_id), int(closure.match_id)
        form = self._forms.get((q, m))
        hops = self.config.loop_redundancy_hops
        if form is not None and (hops or self._reduction is not None):
            return form is LoopForm.REDUNDANT
        if hops == 0:
            return False
        if self._reduction is not None:
            q, m = self._reduction.attachment(q).anchor, self._reduction.attachment(m).anchor
        extra = {id(loop) for loop in batch}
        return self._solver.index.joined_within(_key(q), _key(m), hops, self._solver.base_factors, extra)

    def _admit_between_anchors(self, closure: LoopClosure, batch: list[GuardedLoop]) -> LoopOutcome:
        """Admit a loop with an attached end (reduced graph) as a factor between the anchors, if it can be.

        A scale-free loop takes its length from the estimate; a loop between keyframes on one anchor, or one
        the graph already joins, is left out, but one of the unsettled keyframe that agrees with the estimate
        within its inlier threshold may still settle it (:meth:`settle`).
        """
        assert self._reduction is not None
        q, m = int(closure.query_id), int(closure.match_id)
        measured = self._measure(closure)
        if not measured.metric and not measured.rotation_only:
            measured = self._scaled_by_estimate(q, m, measured)
        cov = loop_covariance(self.config, measured.trans_cov, rotation_only=measured.rotation_only)
        T = measured.T.copy()
        if measured.rotation_only:
            T[:3, 3] = 0.0  # the translation of a rotation-only loop is free
        a, b, T_ab, cov_ab = self._reduction.between(q, m, T, cov)
        unsettled = q == self._reduction.undecided
        at, at_cov = measured.T, cov
        if measured.rotation_only:  # the cameras coincide: localised at the estimate's (< 5 cm) offset
            at = T.copy()
            at[:3, 3] = self._camera_pose(q).between(self._camera_pose(m)).translation()
            at_cov = loop_covariance(self.config, np.eye(3) * MIN_DIRECTION_BASELINE**2)
        if a == b or self._redundant(closure, batch):
            if unsettled:
                ratio = self._agreement(a, b, T_ab, cov_ab)
                if ratio <= 1.0:
                    self._localisations.append(_Localisation(m, at, at_cov, None, ratio))
            return self._left_out(closure)
        loop = self._new_loop(closure, measured, between=(a, b, T_ab, cov_ab))
        batch.append(loop)
        if unsettled:
            self._localisations.append(_Localisation(m, at, at_cov, loop, 0.0))
        return LoopOutcome.ADDED

    def _scaled_by_estimate(self, q: int, m: int, measured: _Measured) -> _Measured:
        """Return a scale-free loop made metric with the length of the estimate, ``sigma`` along it as long.

        A scale-free factor cannot be put on anchors; this keeps its rotation and direction, and its length
        carries (almost) nothing.
        """
        length = float(np.linalg.norm(self._camera_pose(q).between(self._camera_pose(m)).translation()))
        angle = math.asin(min(1.0, self.config.loop_sigma_direction))
        T, trans_cov = metric_loop(self.config, measured.T, length, angle)
        return replace(measured, T=T, trans_cov=trans_cov, metric=True)

    def _agreement(self, a: int, b: int, T_ab: FloatArray, cov: FloatArray) -> float:
        """Return the error of a measurement ``T_a_b`` at the estimate over its chi² inlier threshold."""
        threshold = inlier_threshold(self.config.gnc_inlier_probability, 6)
        if a == b:
            xi = np.asarray(gtsam.Pose3.Logmap(_pose3(invert(T_ab))), dtype=np.float64)
            return float(0.5 * xi @ np.linalg.solve(cov, xi)) / threshold
        _, gaussian = between_factors(self.config, _key(a), _key(b), T_ab, cov)
        return float(gaussian.error(self._solver.values_at({_key(a), _key(b)}))) / threshold

    def settle(self) -> None:
        """Settle the newest keyframe of a reduced graph: into a mapped place, or as a variable of its own.

        :meth:`add_keyframe` calls it for the keyframe before; the loops of a keyframe must be in by then.
        Merged when one of its loops localises it: inserted and accepted by the guard, or left out and within
        its inlier threshold at its arrival (the one furthest inside it wins); the loop's pose is fused with
        the odometry's prediction. A no-op when nothing is unsettled.
        """
        red = self._reduction
        if red is None or red.undecided is None:
            return
        kid, found = red.undecided, self._localisations
        self._localisations = []
        best: _Localisation | None = None
        best_ratio = 1.0
        threshold = inlier_threshold(self.config.gnc_inlier_probability, 6)
        for loc in found:
            ratio = loc.ratio
            if loc.loop is not None:
                if not loc.loop.active or loc.loop.failed:
                    continue
                keys = set(loc.loop.gaussian.keys())
                ratio = float(loc.loop.gaussian.error(self._solver.values_at(keys))) / threshold
            if ratio <= best_ratio:
                best, best_ratio = loc, ratio
        if best is not None:
            by_loop = merge_attachment(red.attachment(best.match_id), best.T, best.covariance)
            odometry = red.attachment(kid)  # where the odometry puts it, seen from the loop's anchor:
            anchor = self._solver.pose(_key(by_loop.anchor)).inverse()
            predicted = anchor.compose(self._attached_pose(odometry)).matrix()
            red.merge(kid, fuse(by_loop, predicted, odometry.covariance))
            self.stats.keyframes_merged += 1
            return
        att = red.promote(kid)
        noise = gtsam.noiseModel.Gaussian.Covariance(att.covariance)
        factor = gtsam.BetweenFactorPose3(_key(att.anchor), _key(kid), _pose3(att.offset), noise)
        self._solver.add_variable(_key(kid), factor, self._attached_pose(att))

    def _attached_pose(self, att: Attachment) -> gtsam.Pose3:
        return self._solver.pose(_key(att.anchor)).compose(_pose3(att.offset))

    def _camera_pose(self, keyframe_id: int) -> gtsam.Pose3:
        """Return the current estimate of a keyframe's camera pose (through its anchor in a reduced graph)."""
        if self._reduction is None or self._reduction.is_variable(keyframe_id):
            return self._solver.pose(_key(keyframe_id))
        return self._attached_pose(self._reduction.attachment(keyframe_id))

    def _odometry_camera_delta(self, a: int, b: int) -> FloatArray | None:
        if not self.sessions.same_session(a, b):
            return None  # odometry of two sessions is in unrelated frames
        return invert(self._nodes[a].camera_odom) @ self._nodes[b].camera_odom

    def _triangulated_scale(self, closure: LoopClosure) -> tuple[float, float] | None:
        """Return ``(distance, ray angle in radians)`` of the best-conditioned triangulation, or None."""
        w, q = self.config.triangulation_window, int(closure.query_id)
        near = sorted(entry for q2 in range(q - w, q + w + 1) for entry in self._by_query.get(q2, ()))
        others = (c for _, c in near)  # in insertion order, as every loop would be
        return best_triangulation(self.config, closure, others, self._odometry_camera_delta)

    def _index_for_triangulation(self, closure: LoopClosure) -> None:
        self._by_query.setdefault(int(closure.query_id), []).append((self._loop_seq, closure))
        self._loop_seq += 1

    def _measure(self, closure: LoopClosure) -> _Measured:
        """Return how a loop would enter: metric (measured or triangulated), scale-free or rotation alone."""
        cfg = self.config
        q, m = int(closure.query_id), int(closure.match_id)
        T = np.asarray(closure.T_query_match, dtype=np.float64).copy()
        scale: float | None = None
        metric = bool(closure.metric_scale)
        trans_cov = np.eye(3) * cfg.loop_sigma_trans**2
        if not metric and cfg.scale_from_triangulation:
            triangulated = self._triangulated_scale(closure)
            if triangulated is not None:
                scale, angle = triangulated
                T, trans_cov = metric_loop(cfg, T, scale, angle)
                metric = True
        form = self._forms.get((q, m))
        shape = form
        if shape is None or shape is LoopForm.REDUNDANT:  # a left-out loop may still settle a keyframe
            coincide = not metric and self._cameras_coincide(q, m)
            shape = LoopForm.ROTATION_ONLY if coincide else LoopForm.AS_MEASURED
        rotation_only = not metric and shape is LoopForm.ROTATION_ONLY
        form = shape if form in (None, LoopForm.REDUNDANT) else form  # left out: :meth:`_left_out` says so
        return _Measured(T, metric, scale, trans_cov, form, rotation_only)

    def _new_loop(
        self,
        closure: LoopClosure,
        measured: _Measured,
        between: tuple[int, int, FloatArray, FloatArray] | None = None,
    ) -> GuardedLoop:
        """Build a loop's factor and record it; ``between``: on anchors ``(a, b, T_a_b, covariance)``."""
        q, m = int(closure.query_id), int(closure.match_id)
        self._forms[q, m] = measured.form
        if between is None:
            factor, gaussian = loop_factors(
                self.config,
                q,
                m,
                measured.T,
                metric=measured.metric,
                trans_cov=measured.trans_cov,
                rotation_only=measured.rotation_only,
            )
        else:
            a, b, T_ab, cov_ab = between
            factor, gaussian = between_factors(self.config, _key(a), _key(b), T_ab, cov_ab)
        loop = GuardedLoop(
            closure=closure,
            factor=factor,
            gaussian=gaussian,
            metric=measured.metric,
            scale=measured.scale,
            rotation_only=measured.rotation_only,
            failed=measured.form is LoopForm.FAILED,
        )
        self._index_for_triangulation(closure)
        self._solver.add_loop(loop)
        self._loop_pairs.add((q, m))
        self.stats.loops += 1
        self.stats.loops_metric += int(measured.metric)
        self.stats.loops_triangulated += int(measured.scale is not None)
        self.stats.loops_rotation_only += int(measured.rotation_only)
        self.stats.loops_failed += int(loop.failed)
        self._records.append(closure)
        if self._store is not None:
            self._store.append_loop(closure, measured.form)
        return loop

    def _cameras_coincide(self, q: int, m: int) -> bool:
        """Return True if the cameras of ``q`` and ``m`` are closer than ``MIN_DIRECTION_BASELINE`` now."""
        gap = self._camera_pose(q).translation() - self._camera_pose(m).translation()
        return float(np.linalg.norm(gap)) < MIN_DIRECTION_BASELINE

    def _loop_failed(self, loop: GuardedLoop) -> None:
        """Record that a loop is left out for good, so that a rebuild leaves it out too."""
        pair = (int(loop.closure.query_id), int(loop.closure.match_id))
        self._forms[pair] = LoopForm.FAILED
        if self._store is not None:
            self._store.set_loop_form(*pair, LoopForm.FAILED)
