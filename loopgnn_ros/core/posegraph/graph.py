"""gtsam pose graph of keyframes: odometry chain, loop closures, robust kernels, GNC outlier guard, iSAM2.

Variables are CAMERA poses ``X_i = T_map_camera_i = T_map_body_i @ body_t_camera``, so a loop closure, which
relates two camera frames (``p_query = T_query_match @ p_match``), is a factor between ``X_query`` and
``X_match`` without any conversion, and a scale-free loop is exactly gtsam's ``EssentialMatrixConstraint``
(rotation + translation direction, 5 dof). The first keyframe gets a tight prior at its odometry pose, so the
``map`` frame coincides with the odometry frame at the start. ``estimate()`` converts back to body poses.
A keyframe of a new odometry session starts a new chain under a loose prior (:mod:`.sessions`).

Metric scale for monocular loops: when two scale-free loops ``(q, m)`` and ``(q2, m2)`` have neighbouring
queries and matches (within ``triangulation_window`` keyframes), the centre of camera ``m`` seen from ``q``
along ``d1`` and from ``q2`` along ``d2`` is triangulated against the odometry baselines ``q -> q2`` and
``m -> m2`` (metric and accurate over a few keyframes):
``s * d1 + R_qm t_m_m2 = t_q_q2 + s2 * R_q_q2 d2``, solved for ``(s, s2)`` by least squares. When the rays
meet at a clear angle, with positive depths and a small residual, the new loop is inserted as a metric
``BetweenFactorPose3`` with translation ``s * d1`` and a translation covariance of ``s * sigma_direction``
across the ray and ``s * sigma_direction / sin(angle)`` along it; otherwise it stays scale-free. The scale
is the odometry's: triangulation fixes the loop's length, not a scale drift of the odometry itself.

Outlier guard ``gnc``: after new loops enter iSAM2, the factors on their window (the keyframes within
``guard_window`` of each loop's ends, :mod:`.window`) are checked against their chi² inlier threshold
(``gnc_inlier_probability``; twice that for factors GNC already accepted) at the new estimate. If any
accepted factor lies outside (or a rejected loop inside), GNC (``GncLMOptimizer``, truncated least squares,
the same thresholds) solves the window's problem: its prior and odometry factors as known inliers, its
border held at the estimate from before the new loops with its iSAM2 marginal, and the loops with both
ends inside; loops whose GNC weight falls below 0.5 are removed from iSAM2 and re-inserted if a later run
accepts them. ``guard_window`` 0 checks and judges the whole graph. Both cost what the window holds, not
what the graph does.
Robust kernels act on the loops inside iSAM2 only.

Degenerate loops: a scale-free loop between cameras closer than ``MIN_DIRECTION_BASELINE`` in the current
estimate (a revisit at the same pose) enters as a rotation-only ``BetweenFactorPose3``: the direction of so
short a baseline is noise, and the ``EssentialMatrixConstraint`` is singular there (indeterminate at 0.1 mm,
NaN at 0). An iSAM2 update that raises anyway is rolled back by a rebuild without the loops it brought in,
which are left out for good (:mod:`.isam`). The store keeps each loop's :class:`LoopForm`, so a restart
repeats these decisions.

How a loop enters (its form, redundancy, anchors) is :mod:`.admission`. With ``reduce_graph`` a revisiting
keyframe settles into the variables of the place it revisits instead of adding one (:mod:`.reduction`), so
the graph grows with the places, not with the time.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import invert, is_valid_pose
from loopgnn_ros.core.posegraph.admission import LoopAdmission, _Localisation, _Node
from loopgnn_ros.core.posegraph.config import PoseGraphConfig
from loopgnn_ros.core.posegraph.errors import InvalidInputError
from loopgnn_ros.core.posegraph.gnc import GuardedLoop
from loopgnn_ros.core.posegraph.isam import LoopSolver
from loopgnn_ros.core.posegraph.noise import key as _key
from loopgnn_ros.core.posegraph.noise import (
    odometry_noise,
)
from loopgnn_ros.core.posegraph.noise import pose3 as _pose3
from loopgnn_ros.core.posegraph.reduction import GraphReduction
from loopgnn_ros.core.posegraph.results import LoopEdge, LoopOutcome, PoseGraphStats
from loopgnn_ros.core.posegraph.sessions import SessionBook
from loopgnn_ros.core.posegraph.store import PoseGraphStore
from loopgnn_ros.core.types import Keyframe, LoopClosure, StampedPose

__all__ = ["PoseGraph"]

_LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


class PoseGraph(LoopAdmission):
    """Incremental (iSAM2) pose graph over keyframes, with persistence of its measurements."""

    def __init__(self, config: PoseGraphConfig | None = None, store: PoseGraphStore | None = None) -> None:
        self.config = config or PoseGraphConfig()
        self._store: PoseGraphStore | None = None
        if store is not None:
            stored = store.extrinsic()
            if stored is not None and not np.allclose(stored, self.config.extrinsic, atol=1e-9):
                _LOG.warning("%s: using the stored body_t_camera instead of the configured one", store.path)
                self.config = replace(self.config, body_t_camera=tuple(float(v) for v in stored.ravel()))
        stored_forms = {} if store is None else store.loop_forms()
        self._forms = dict(stored_forms)  # how each loop entered the graph, repeated by every rebuild
        self._reset()
        if store is not None:
            self._replay(store.records())
            for (q, m), form in self._forms.items():  # decided afresh (an older file) or failed in the replay
                if stored_forms.get((q, m)) is not form:
                    store.set_loop_form(q, m, form)
            store.set_extrinsic(self.config.extrinsic)
            self._store = store

    def _reset(self) -> None:
        self._ext = self.config.extrinsic
        self._ext_inv = invert(self._ext)
        self._nodes: dict[int, _Node] = {}
        self._order: list[int] = []
        self._records: list[Keyframe | LoopClosure] = []  # every measurement in the graph, in order
        self._loop_pairs: set[tuple[int, int]] = set()
        self._by_query: dict[int, list[tuple[int, LoopClosure]]] = {}  # (insertion number, loop) by query
        self._pending: deque[LoopClosure] = deque()
        self.sessions = SessionBook()
        self.stats = PoseGraphStats()
        self._solver = LoopSolver(self.config, self.stats, self._loop_failed)
        self._reduction = GraphReduction() if self.config.reduce_graph else None
        self._loop_seq = 0  # loops indexed for triangulation, in order
        self._localisations: list[_Localisation] = []  # of the unsettled keyframe (reduced graph)

    @property
    def body_t_camera(self) -> FloatArray:
        """Return the camera extrinsic ``T_body_camera`` loop closures are interpreted with."""
        return self._ext.copy()

    def set_extrinsic(self, body_t_camera: npt.ArrayLike) -> bool:
        """Use another camera extrinsic and rebuild the graph from its measurements if it changed.

        Returns:
            True if the extrinsic changed (and the graph was rebuilt).

        Raises:
            ValueError: if ``body_t_camera`` is not a rigid 4x4 transform.
        """
        ext = np.asarray(body_t_camera, dtype=np.float64)
        if ext.shape != (4, 4) or not is_valid_pose(ext):
            raise ValueError("body_t_camera must be a rigid 4x4 transform")
        if np.allclose(ext, self._ext, atol=1e-9):
            return False
        _LOG.info("camera extrinsic changed: rebuilding the pose graph (%d keyframes)", len(self._order))
        records, pending, store = list(self._records), list(self._pending), self._store
        self.config = replace(self.config, body_t_camera=tuple(float(v) for v in ext.ravel()))
        self._store = None
        self._reset()
        self._replay(records)
        self._pending.extend(pending)
        self._store = store
        if store is not None:
            store.set_extrinsic(ext)
        return True

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(
        cls, path: str | Path, config: PoseGraphConfig | None = None, *, min_free_bytes: int = 0
    ) -> PoseGraph:
        """Open (or create) a persistent pose graph at ``path`` and rebuild it; ``""`` keeps it in memory.

        Raises:
            PoseGraphStoreError: if the file is not a pose-graph database, a record is corrupt, another
                process holds the file, or its file system is read-only or has less than ``min_free_bytes``.
        """
        if str(path) in ("", ":memory:"):
            return cls(config)
        return cls(config, PoseGraphStore(Path(path), min_free_bytes=min_free_bytes))

    def _replay(self, records: Iterable[Keyframe | LoopClosure]) -> None:
        n = 0
        for record in records:
            if isinstance(record, Keyframe):
                self.add_keyframe(record)
            else:
                self.add_loop(record)
            n += 1
        _LOG.info("rebuilt pose graph from %d stored measurements (%d keyframes)", n, len(self._order))

    def close(self) -> None:
        """Close the backing file, if any."""
        if self._store is not None:
            self._store.close()
            self._store = None

    def __enter__(self) -> PoseGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ keyframes
    @property
    def keyframe_ids(self) -> list[int]:
        """Return the keyframe ids in insertion order."""
        return list(self._order)

    def __len__(self) -> int:
        return len(self._order)

    @property
    def variable_count(self) -> int:
        """Return the camera-pose variables of the graph: every keyframe, or in a reduced graph fewer."""
        return len(self._solver.base_factors)

    def __contains__(self, keyframe_id: object) -> bool:
        return keyframe_id in self._nodes

    def add_keyframe(self, keyframe: Keyframe) -> bool:
        """Add a keyframe: a prior for the first, an odometry factor to the previous one otherwise.

        A keyframe whose ``session`` differs from the previous keyframe's starts a new chain: no odometry
        factor, a loose prior at the previous keyframe's estimate instead.
        An iSAM2 update that raises is rolled back; the keyframe stays in (``stats.isam_failures``).

        Returns:
            True if added, False for a duplicate id (already in the graph).

        Raises:
            InvalidInputError: for a non-finite or non-rigid pose, a negative id or an id below the newest.
        """
        kid = int(keyframe.id)
        if kid in self._nodes:
            self.stats.duplicates += 1
            return False
        if kid < 0:
            raise InvalidInputError(f"keyframe id {kid} is negative")
        if not is_valid_pose(keyframe.pose):
            raise InvalidInputError(f"keyframe {kid}: pose is not a finite rigid 4x4 transform")
        if self._order and kid < self._order[-1]:
            raise InvalidInputError(
                f"keyframe {kid} arrived after keyframe {self._order[-1]}: ids must increase"
            )
        pose = np.asarray(keyframe.pose, dtype=np.float64)
        node = _Node(keyframe=keyframe, camera_odom=pose @ self._ext)
        prev = self._nodes[self._order[-1]] if self._order else None
        new_session = prev is not None and int(keyframe.session) != int(prev.keyframe.session)
        self.settle()
        if self._reduction is not None and prev is not None and not new_session:
            noise = odometry_noise(self.config, prev.keyframe, node.keyframe, self._ext_inv)
            delta = invert(prev.camera_odom) @ node.camera_odom
            self._reduction.extend(prev.keyframe.id, kid, delta, np.asarray(noise.covariance()))
        else:
            factor, initial = self._chain_factor(prev, node, new_session)
            self._solver.add_variable(_key(kid), factor, initial)  # a failed update is rolled back inside
        self._nodes[kid] = node
        self._order.append(kid)
        self.sessions.add(kid, int(keyframe.session))
        self.stats.keyframes += 1
        self._records.append(keyframe)
        if self._store is not None:
            starts = new_session or (prev is None and keyframe.session != 0)
            self._store.append_keyframe(keyframe, new_session=starts)
        self._flush_pending()
        return True

    def _chain_factor(self, prev: _Node | None, node: _Node, new_session: bool) -> tuple[Any, gtsam.Pose3]:
        """Return the factor tying a new keyframe to the graph and its initial estimate.

        The first keyframe: a tight prior at its odometry pose. The first of a new session: a loose prior at
        the previous keyframe's estimate. Otherwise: the odometry factor from the previous keyframe.
        """
        cfg = self.config
        key = _key(node.keyframe.id)
        if prev is None or new_session:
            loose = [cfg.session_prior_sigma_rot] * 3 + [cfg.session_prior_sigma_trans] * 3
            tight = [cfg.prior_sigma_rot] * 3 + [cfg.prior_sigma_trans] * 3
            at = _pose3(node.camera_odom) if prev is None else self._camera_pose(prev.keyframe.id)
            noise = gtsam.noiseModel.Diagonal.Sigmas(loose if new_session else tight)
            if new_session:
                _LOG.info(
                    "keyframe %d starts odometry session %d: a new chain, loosely anchored",
                    node.keyframe.id,
                    node.keyframe.session,
                )
            return gtsam.PriorFactorPose3(key, at, noise), at
        delta = invert(prev.camera_odom) @ node.camera_odom
        noise = odometry_noise(cfg, prev.keyframe, node.keyframe, self._ext_inv)
        factor = gtsam.BetweenFactorPose3(_key(prev.keyframe.id), key, _pose3(delta), noise)
        return factor, self._camera_pose(prev.keyframe.id).compose(_pose3(delta))

    # ------------------------------------------------------------------ loops
    @property
    def pending_loops(self) -> int:
        """Return the number of loops waiting for their keyframes."""
        return len(self._pending)

    def add_loop(self, closure: LoopClosure) -> LoopOutcome:
        """Add a loop closure (metric or scale-free); buffer it while a keyframe is unknown.

        Returns:
            ``ADDED``, ``PENDING`` (waiting for a keyframe) or ``DUPLICATE`` (same pair seen before).

        Raises:
            InvalidInputError: for a non-finite/non-rigid transform, a zero translation on a scale-free loop
                or a loop of a keyframe with itself.
        """
        return self.add_loops([closure])[0]

    def add_loops(self, closures: Sequence[LoopClosure]) -> list[LoopOutcome]:
        """Add several loop closures (e.g. one keyframe's) in one iSAM2 update and one outlier check.

        The outcome of each closure is that of :meth:`add_loop`; only the optimisation is shared.
        A scale-free loop between (nearly) coincident cameras enters as rotation alone. If the iSAM2 update
        raises, it is rolled back and the batch's loops are left out for good (``stats.loops_failed``).

        Raises:
            InvalidInputError: as :meth:`add_loop`, before any closure of the batch is added.
        """
        for closure in closures:
            self.check_loop(closure)
        outcomes: list[LoopOutcome] = []
        ready: list[GuardedLoop] = []
        for closure in closures:
            q, m = int(closure.query_id), int(closure.match_id)
            if (q, m) in self._loop_pairs:
                self.stats.duplicates += 1
                outcomes.append(LoopOutcome.DUPLICATE)
            elif q not in self._nodes or m not in self._nodes:
                self._buffer(closure)
                outcomes.append(LoopOutcome.PENDING)
            else:
                outcomes.append(self._admit(closure, ready))
        self._solver.commit(ready)
        return outcomes

    @staticmethod
    def check_loop(closure: LoopClosure) -> None:
        """Check that a loop closure can enter a graph (whatever the graph holds).

        Raises:
            InvalidInputError: as :meth:`add_loop`.
        """
        q, m = int(closure.query_id), int(closure.match_id)
        if q == m:
            raise InvalidInputError(f"loop closure of keyframe {q} with itself")
        T = np.asarray(closure.T_query_match, dtype=np.float64)
        if not is_valid_pose(T):
            raise InvalidInputError(f"loop {q}->{m}: T_query_match is not a finite rigid 4x4 transform")
        if not closure.metric_scale and float(np.linalg.norm(T[:3, 3])) < 1e-9:
            raise InvalidInputError(f"loop {q}->{m}: scale-free loop with a zero translation direction")

    def _buffer(self, closure: LoopClosure) -> None:
        if self.config.max_pending_loops == 0:
            self.stats.pending_dropped += 1
            return
        if len(self._pending) >= self.config.max_pending_loops:
            self._pending.popleft()
            self.stats.pending_dropped += 1
        self._pending.append(closure)

    def _flush_pending(self) -> None:
        if not self._pending:
            return
        ready = [c for c in self._pending if c.query_id in self._nodes and c.match_id in self._nodes]
        if not ready:
            return
        self._pending = deque(
            c for c in self._pending if not (c.query_id in self._nodes and c.match_id in self._nodes)
        )
        loops: list[GuardedLoop] = []
        for closure in ready:
            if (closure.query_id, closure.match_id) not in self._loop_pairs:
                self._admit(closure, loops)
        self._solver.commit(loops)

    # ------------------------------------------------------------------ results
    def _values(self) -> gtsam.Values:
        return self._solver.values()

    def estimate(self) -> dict[int, FloatArray]:
        """Return the optimised body poses ``T_map_body`` by keyframe id."""
        if not self._order:
            return {}
        values = self._values()
        if self._reduction is None:
            return {kid: values.atPose3(_key(kid)).matrix() @ self._ext_inv for kid in self._order}
        anchors: dict[int, FloatArray] = {}
        out: dict[int, FloatArray] = {}
        for kid in self._order:
            att = self._reduction.attachment(kid)
            at = anchors.get(att.anchor)
            if at is None:
                at = anchors[att.anchor] = values.atPose3(_key(att.anchor)).matrix()
            out[kid] = at @ att.offset @ self._ext_inv
        return out

    def trajectory(self, estimate: dict[int, FloatArray] | None = None) -> list[StampedPose]:
        """Return the optimised keyframe poses sorted by stamp (of ``estimate``, else of :meth:`estimate`)."""
        est = self.estimate() if estimate is None else estimate
        poses = [StampedPose(self._nodes[k].keyframe.stamp_ns, est[k]) for k in self._order]
        return sorted(poses, key=lambda p: p.stamp_ns)

    def map_t_odom(self) -> FloatArray | None:
        """Return the correction ``T_map_odom`` at the newest keyframe; None while the graph is empty.

        ``T_map_odom = T_map_body · T_odom_body⁻¹``: the optimised pose of the newest keyframe composed
        with the inverse of the odometry pose it arrived with (the ``map → odom`` transform of
        rtabmap_ros and slam_toolbox).
        """
        if not self._order:
            return None
        kid = self._order[-1]
        map_body = self._camera_pose(kid).matrix() @ self._ext_inv
        return np.asarray(map_body @ invert(np.asarray(self._nodes[kid].keyframe.pose)), dtype=np.float64)

    def odometry_edges(self) -> list[tuple[int, int]]:
        """Return the ``(previous, next)`` keyframe id pairs of the odometry chains (none across sessions)."""
        pairs = zip(self._order[:-1], self._order[1:], strict=True)
        return [(a, b) for a, b in pairs if self.sessions.same_session(a, b)]

    @property
    def store_write_failures(self) -> int:
        """Return the measurements the graph's file could not take because its disk was full."""
        return 0 if self._store is None else self._store.write_failures

    def unanchored_sessions(self) -> list[int]:
        """Return the sessions no accepted loop closure connects to the first one (still loosely anchored)."""
        return self.sessions.unanchored(
            (lp.closure.query_id, lp.closure.match_id) for lp in self._solver.loops if lp.active
        )

    def loop_edges(self) -> list[LoopEdge]:
        """Return every inserted loop closure with its current guard decision."""
        return [
            LoopEdge(lp.closure, lp.metric, lp.scale, lp.active, lp.rotation_only, lp.failed)
            for lp in self._solver.loops
        ]
