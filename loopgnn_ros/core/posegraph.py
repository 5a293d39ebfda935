"""gtsam pose graph of keyframes: odometry chain, loop closures, robust kernels, GNC outlier guard, iSAM2.

Variables are CAMERA poses ``X_i = T_map_camera_i = T_map_body_i @ body_t_camera``, so a loop closure, which
relates two camera frames (``p_query = T_query_match @ p_match``), is a factor between ``X_query`` and
``X_match`` without any conversion, and a scale-free loop is exactly gtsam's ``EssentialMatrixConstraint``
(rotation + translation direction, 5 dof). The first keyframe gets a tight prior at its odometry pose, so the
``map`` frame coincides with the odometry frame at the start. ``estimate()`` converts back to body poses.

Metric scale for monocular loops: when two scale-free loops ``(q, m)`` and ``(q2, m2)`` have neighbouring
queries and matches (within ``triangulation_window`` keyframes), the centre of camera ``m`` seen from ``q``
along ``d1`` and from ``q2`` along ``d2`` is triangulated against the odometry baselines ``q -> q2`` and
``m -> m2`` (metric and accurate over a few keyframes):
``s * d1 + R_qm t_m_m2 = t_q_q2 + s2 * R_q_q2 d2``, solved for ``(s, s2)`` by least squares. When the rays
meet at a clear angle, with positive depths and a small residual, the new loop is inserted as a metric
``BetweenFactorPose3`` with translation ``s * d1`` and a translation covariance of ``s * sigma_direction``
across the ray and ``s * sigma_direction / sin(angle)`` along it; otherwise it stays scale-free. The scale
is the odometry's: triangulation fixes the loop's length, not a scale drift of the odometry itself.

Outlier guard ``gnc``: after a new loop enters iSAM2, every factor is checked against its chi² inlier
threshold (``gnc_inlier_probability``; twice that for factors GNC already accepted) at the new estimate.
If any accepted factor lies outside (or a rejected loop inside), the whole batch graph (prior and odometry
as known inliers) is solved with ``GncLMOptimizer`` (truncated least squares, the same thresholds); loops
whose GNC weight falls below 0.5 are removed from iSAM2 and re-inserted if a later run accepts them.
Robust kernels act on the loops inside iSAM2 only.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, invert, is_valid_pose, matrix_to_quaternion
from loopgnn_ros.core.posegraph_store import PoseGraphStore, PoseGraphStoreError
from loopgnn_ros.core.types import Keyframe, LoopClosure, StampedPose

__all__ = [
    "OUTLIER_GUARDS",
    "ROBUST_KERNELS",
    "InvalidInputError",
    "LoopEdge",
    "PoseGraph",
    "PoseGraphConfig",
    "PoseGraphStoreError",
    "triangulate_loop_scale",
    "write_tum",
]

_LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

ROBUST_KERNELS: tuple[str, ...] = ("huber", "cauchy", "dcs", "none")
OUTLIER_GUARDS: tuple[str, ...] = ("gnc", "none")
_GNC_SLACK = 2.0  # factor on the inlier threshold for factors GNC has already accepted


class InvalidInputError(ValueError):
    """Raised for a keyframe or loop closure that cannot enter the graph (NaN, not rigid, out of order)."""


@dataclass(frozen=True)
class PoseGraphConfig:
    """Settings of the pose graph; mirrored one-to-one by the ``pose_graph`` node parameters.

    Sigmas are standard deviations: rotations in radians, translations in metres, per factor.
    """

    robust_kernel: str = "huber"  # loop factors: huber | cauchy | dcs | none
    robust_parameter: float = 1.345  # huber / cauchy k, dcs phi (whitened units)
    odometry_sigma_rot: float = 0.01  # between consecutive keyframes
    odometry_sigma_trans: float = 0.05
    use_keyframe_covariance: bool = False  # odometry noise from cov(k) - cov(k-1) when valid, else sigmas
    prior_sigma_rot: float = 1e-4
    prior_sigma_trans: float = 1e-4
    loop_sigma_rot: float = 0.02
    loop_sigma_trans: float = 0.1  # metric loops
    loop_sigma_direction: float = 0.05  # scale-free loops: translation direction (radians on the sphere)
    outlier_guard: str = "gnc"  # gnc | none
    gnc_inlier_probability: float = 0.99  # chi² quantile of the per-loop inlier threshold
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    extra_isam2_updates: int = 2  # extra iSAM2 iterations after a loop changes the graph
    scale_from_triangulation: bool = True
    triangulation_window: int = 3  # neighbouring loops: |q - q2| and |m - m2| at most this many ids
    triangulation_min_angle_deg: float = 3.0
    triangulation_max_residual_ratio: float = 0.2
    max_pending_loops: int = 256  # loops waiting for their keyframes
    body_t_camera: tuple[float, ...] = tuple(float(v) for v in BODY_T_OPTICAL.ravel())  # 16, row-major

    def __post_init__(self) -> None:
        """Validate the settings."""
        if self.robust_kernel not in ROBUST_KERNELS:
            raise ValueError(f"robust_kernel {self.robust_kernel!r} unknown: use one of {ROBUST_KERNELS}")
        if self.outlier_guard not in OUTLIER_GUARDS:
            raise ValueError(f"outlier_guard {self.outlier_guard!r} unknown: use one of {OUTLIER_GUARDS}")
        sigmas = {
            "odometry_sigma_rot": self.odometry_sigma_rot,
            "odometry_sigma_trans": self.odometry_sigma_trans,
            "prior_sigma_rot": self.prior_sigma_rot,
            "prior_sigma_trans": self.prior_sigma_trans,
            "loop_sigma_rot": self.loop_sigma_rot,
            "loop_sigma_trans": self.loop_sigma_trans,
            "loop_sigma_direction": self.loop_sigma_direction,
            "robust_parameter": self.robust_parameter,
        }
        for name, value in sigmas.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if not 0.0 < self.gnc_inlier_probability < 1.0:
            raise ValueError(f"gnc_inlier_probability must be in (0, 1), got {self.gnc_inlier_probability}")
        if len(self.body_t_camera) != 16 or not is_valid_pose(np.asarray(self.body_t_camera).reshape(4, 4)):
            raise ValueError("body_t_camera must be 16 row-major values of a rigid 4x4 transform")
        if self.max_pending_loops < 0 or self.relinearize_skip < 1 or self.triangulation_window < 1:
            raise ValueError("max_pending_loops >= 0, relinearize_skip >= 1 and triangulation_window >= 1")

    @property
    def extrinsic(self) -> FloatArray:
        """Return ``T_body_camera`` as a 4x4 matrix."""
        return np.asarray(self.body_t_camera, dtype=np.float64).reshape(4, 4)


@dataclass(frozen=True)
class LoopEdge:
    """A loop closure in the graph: its measurement, how it entered and whether the guard accepts it."""

    closure: LoopClosure
    metric: bool  # inserted as a metric BetweenFactorPose3 (measured or triangulated scale)
    scale: float | None  # the triangulated distance when the scale came from triangulation
    active: bool  # currently in iSAM2 (False: rejected by the outlier guard)


@dataclass
class _Loop:
    closure: LoopClosure
    factor: Any  # with the robust kernel: what iSAM2 optimises
    gaussian: Any  # the same measurement without kernel: what the guard tests
    metric: bool
    scale: float | None
    active: bool = False
    isam_index: int | None = None
    judged: bool = False  # a GNC run has classified it


@dataclass
class _Node:
    keyframe: Keyframe
    camera_odom: FloatArray  # T_odom_camera from the odometry pose
    loops: list[int] = field(default_factory=list)


def _pose3(matrix: FloatArray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(matrix, dtype=np.float64))


def _key(keyframe_id: int) -> int:
    return int(gtsam.symbol("x", int(keyframe_id)))


def _covariance_valid(cov: FloatArray) -> bool:
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T, atol=1e-9):
        return False
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return False
    return bool(np.min(np.diag(c)) > 1e-12)


def _ros_to_gtsam_cov(cov: FloatArray) -> FloatArray:
    """Reorder a ROS (x y z roll pitch yaw) covariance to gtsam's Pose3 tangent order (rot, trans)."""
    order = [3, 4, 5, 0, 1, 2]
    return np.asarray(cov, dtype=np.float64)[np.ix_(order, order)]


def triangulate_loop_scale(
    d1: npt.ArrayLike,
    R_qm: npt.ArrayLike,
    d2: npt.ArrayLike,
    T_q_q2: npt.ArrayLike,
    t_m_m2: npt.ArrayLike,
    *,
    min_angle_deg: float = 3.0,
    max_residual_ratio: float = 0.2,
) -> tuple[float, float] | None:
    """Triangulate the distance of two loop closures' match cameras from their query cameras.

    Loop 1 sees match camera ``m`` from query camera ``q`` in direction ``d1`` (rotation ``R_qm``); loop 2
    sees ``m2`` from ``q2`` in direction ``d2``. With the metric odometry ``T_q_q2`` (camera q2 in q) and
    ``t_m_m2`` (centre of m2 in camera m), solve ``s d1 + R_qm t_m_m2 = t_q_q2 + s2 R_q_q2 d2``.

    Returns:
        ``(s, s2)``, the distances ``|c_m - c_q|`` and ``|c_m2 - c_q2|``, or None when the rays are too close
        to parallel, a depth is not positive, or the residual exceeds ``max_residual_ratio`` of the baseline.
    """
    u1 = np.asarray(d1, dtype=np.float64).reshape(3)
    u2 = np.asarray(d2, dtype=np.float64).reshape(3)
    u1 = u1 / np.linalg.norm(u1)
    u2 = u2 / np.linalg.norm(u2)
    T = np.asarray(T_q_q2, dtype=np.float64)
    ray2 = T[:3, :3] @ u2
    angle = math.degrees(math.acos(float(np.clip(abs(u1 @ ray2), -1.0, 1.0))))
    if angle < min_angle_deg:
        return None
    b = T[:3, 3] - np.asarray(R_qm, dtype=np.float64)[:3, :3] @ np.asarray(t_m_m2, dtype=np.float64).reshape(
        3
    )
    baseline = float(np.linalg.norm(b))
    if baseline < 1e-6:
        return None
    A = np.stack([u1, -ray2], axis=1)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    s, s2 = float(x[0]), float(x[1])
    if s <= 0.0 or s2 <= 0.0:
        return None
    if float(np.linalg.norm(A @ x - b)) > max_residual_ratio * baseline:
        return None
    return s, s2


class PoseGraph:
    """Incremental (iSAM2) pose graph over keyframes, with persistence of its measurements."""

    def __init__(self, config: PoseGraphConfig | None = None, store: PoseGraphStore | None = None) -> None:
        self.config = config or PoseGraphConfig()
        self._store: PoseGraphStore | None = None
        if store is not None:
            stored = store.extrinsic()
            if stored is not None and not np.allclose(stored, self.config.extrinsic, atol=1e-9):
                _LOG.warning("%s: using the stored body_t_camera instead of the configured one", store.path)
                self.config = replace(self.config, body_t_camera=tuple(float(v) for v in stored.ravel()))
        self._reset()
        if store is not None:
            self._replay(store.records())
            store.set_extrinsic(self.config.extrinsic)
            self._store = store

    def _reset(self) -> None:
        self._ext = self.config.extrinsic
        self._ext_inv = invert(self._ext)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._nodes: dict[int, _Node] = {}
        self._order: list[int] = []
        self._records: list[Keyframe | LoopClosure] = []  # every measurement in the graph, in order
        self._base_factors: list[Any] = []  # prior + odometry, always inliers
        self._loops: list[_Loop] = []
        self._loop_pairs: set[tuple[int, int]] = set()
        self._pending: deque[LoopClosure] = deque()
        self._estimate: gtsam.Values | None = None
        self._thresholds: dict[int, float] = {}
        self.stats: dict[str, int] = {
            "keyframes": 0,
            "loops": 0,
            "loops_metric": 0,
            "loops_triangulated": 0,
            "loops_rejected": 0,
            "pending_dropped": 0,
            "duplicates": 0,
            "gnc_runs": 0,
            "gnc_failures": 0,
        }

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
    def open(cls, path: str | Path, config: PoseGraphConfig | None = None) -> PoseGraph:
        """Open (or create) a persistent pose graph at ``path`` and rebuild it; ``""`` keeps it in memory.

        Raises:
            PoseGraphStoreError: if the file is not a pose-graph database or a record is corrupt.
        """
        if str(path) in ("", ":memory:"):
            return cls(config)
        return cls(config, PoseGraphStore(Path(path)))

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

    # ------------------------------------------------------------------ noise models
    def _odometry_noise(self, prev: Keyframe, cur: Keyframe, T_ci_cj: FloatArray) -> Any:
        cfg = self.config
        cov_b: FloatArray | None = None
        if (
            cfg.use_keyframe_covariance
            and _covariance_valid(prev.covariance)
            and _covariance_valid(cur.covariance)
        ):
            delta = _ros_to_gtsam_cov(cur.covariance) - _ros_to_gtsam_cov(prev.covariance)
            if _covariance_valid(delta):
                cov_b = delta
        if cov_b is None:
            sig = [cfg.odometry_sigma_rot] * 3 + [cfg.odometry_sigma_trans] * 3
            cov_b = np.diag(np.square(sig))
        # body-frame delta noise -> camera-frame delta noise: xi_c = Ad(E^-1) xi_b
        ad = _pose3(self._ext_inv).AdjointMap()
        cov_c = ad @ cov_b @ ad.T
        return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov_c + cov_c.T))

    def _robust(self, base: Any) -> Any:
        cfg = self.config
        kernel = cfg.robust_kernel
        if kernel == "none":
            return base
        est = gtsam.noiseModel.mEstimator
        kernels: dict[str, Any] = {"huber": est.Huber, "cauchy": est.Cauchy, "dcs": est.DCS}
        m = kernels[kernel].Create(cfg.robust_parameter)
        return gtsam.noiseModel.Robust.Create(m, base)

    # ------------------------------------------------------------------ keyframes
    @property
    def keyframe_ids(self) -> list[int]:
        """Return the keyframe ids in insertion order."""
        return list(self._order)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, keyframe_id: object) -> bool:
        return keyframe_id in self._nodes

    def add_keyframe(self, keyframe: Keyframe) -> bool:
        """Add a keyframe: a prior for the first, an odometry factor to the previous one otherwise.

        Returns:
            True if added, False for a duplicate id (already in the graph).

        Raises:
            InvalidInputError: for a non-finite or non-rigid pose, a negative id or an id below the newest.
        """
        kid = int(keyframe.id)
        if kid in self._nodes:
            self.stats["duplicates"] += 1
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
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        key = _key(kid)
        factor: Any
        if not self._order:
            sig = [self.config.prior_sigma_rot] * 3 + [self.config.prior_sigma_trans] * 3
            factor = gtsam.PriorFactorPose3(
                key, _pose3(node.camera_odom), gtsam.noiseModel.Diagonal.Sigmas(sig)
            )
            values.insert(key, _pose3(node.camera_odom))
        else:
            prev = self._nodes[self._order[-1]]
            delta = invert(prev.camera_odom) @ node.camera_odom
            noise = self._odometry_noise(prev.keyframe, keyframe, delta)
            factor = gtsam.BetweenFactorPose3(_key(prev.keyframe.id), key, _pose3(delta), noise)
            prev_est = self._values().atPose3(_key(prev.keyframe.id))
            values.insert(key, prev_est.compose(_pose3(delta)))
        graph.add(factor)
        self._isam.update(graph, values)
        self._estimate = None
        self._base_factors.append(factor)
        self._nodes[kid] = node
        self._order.append(kid)
        self.stats["keyframes"] += 1
        self._records.append(keyframe)
        if self._store is not None:
            self._store.append_keyframe(keyframe)
        self._flush_pending()
        return True

    # ------------------------------------------------------------------ loops
    @property
    def pending_loops(self) -> int:
        """Return the number of loops waiting for their keyframes."""
        return len(self._pending)

    def add_loop(self, closure: LoopClosure) -> str:
        """Add a loop closure (metric or scale-free); buffer it while a keyframe is unknown.

        Returns:
            ``"added"``, ``"pending"`` (waiting for a keyframe) or ``"duplicate"`` (same pair seen before).

        Raises:
            InvalidInputError: for a non-finite/non-rigid transform, a zero translation on a scale-free loop
                or a loop of a keyframe with itself.
        """
        q, m = int(closure.query_id), int(closure.match_id)
        if q == m:
            raise InvalidInputError(f"loop closure of keyframe {q} with itself")
        T = np.asarray(closure.T_query_match, dtype=np.float64)
        if not is_valid_pose(T):
            raise InvalidInputError(f"loop {q}->{m}: T_query_match is not a finite rigid 4x4 transform")
        if not closure.metric_scale and float(np.linalg.norm(T[:3, 3])) < 1e-9:
            raise InvalidInputError(f"loop {q}->{m}: scale-free loop with a zero translation direction")
        if (q, m) in self._loop_pairs:
            self.stats["duplicates"] += 1
            return "duplicate"
        if q not in self._nodes or m not in self._nodes:
            if self.config.max_pending_loops == 0:
                self.stats["pending_dropped"] += 1
                return "pending"
            if len(self._pending) >= self.config.max_pending_loops:
                self._pending.popleft()
                self.stats["pending_dropped"] += 1
            self._pending.append(closure)
            return "pending"
        self._insert_loop(closure)
        return "added"

    def _flush_pending(self) -> None:
        if not self._pending:
            return
        ready = [c for c in self._pending if c.query_id in self._nodes and c.match_id in self._nodes]
        if not ready:
            return
        self._pending = deque(
            c for c in self._pending if not (c.query_id in self._nodes and c.match_id in self._nodes)
        )
        for closure in ready:
            if (closure.query_id, closure.match_id) not in self._loop_pairs:
                self._insert_loop(closure)

    def _odometry_camera_delta(self, a: int, b: int) -> FloatArray:
        return invert(self._nodes[a].camera_odom) @ self._nodes[b].camera_odom

    def _triangulated_scale(self, closure: LoopClosure) -> tuple[float, float] | None:
        """Return ``(distance, ray angle in radians)`` of the best-conditioned triangulation, or None."""
        cfg = self.config
        q, m = int(closure.query_id), int(closure.match_id)
        T1 = np.asarray(closure.T_query_match, dtype=np.float64)
        best: tuple[float, float] | None = None
        for other in self._loops:
            c2 = other.closure
            if c2.metric_scale:
                continue
            q2, m2 = int(c2.query_id), int(c2.match_id)
            if (
                (q2, m2) == (q, m)
                or abs(q2 - q) > cfg.triangulation_window
                or abs(m2 - m) > cfg.triangulation_window
            ):
                continue
            T2 = np.asarray(c2.T_query_match, dtype=np.float64)
            T_q_q2 = self._odometry_camera_delta(q, q2)
            t_m_m2 = self._odometry_camera_delta(m, m2)[:3, 3]
            sol = triangulate_loop_scale(
                T1[:3, 3],
                T1[:3, :3],
                T2[:3, 3],
                T_q_q2,
                t_m_m2,
                min_angle_deg=cfg.triangulation_min_angle_deg,
                max_residual_ratio=cfg.triangulation_max_residual_ratio,
            )
            if sol is None:
                continue
            ray2 = T_q_q2[:3, :3] @ (T2[:3, 3] / np.linalg.norm(T2[:3, 3]))
            angle = math.acos(float(np.clip(abs(ray2 @ (T1[:3, 3] / np.linalg.norm(T1[:3, 3]))), -1.0, 1.0)))
            if best is None or angle > best[1]:
                best = (sol[0], angle)
        return best

    def _insert_loop(self, closure: LoopClosure) -> None:
        cfg = self.config
        q, m = int(closure.query_id), int(closure.match_id)
        T = np.asarray(closure.T_query_match, dtype=np.float64).copy()
        scale: float | None = None
        metric = bool(closure.metric_scale)
        factor: Any
        gaussian: Any
        trans_cov = np.eye(3) * cfg.loop_sigma_trans**2
        if not metric and cfg.scale_from_triangulation:
            triangulated = self._triangulated_scale(closure)
            if triangulated is not None:
                scale, angle = triangulated
                d = T[:3, 3] / np.linalg.norm(T[:3, 3])
                T[:3, 3] = d * scale
                metric = True
                # direction noise: lateral s*sigma, depth s*sigma/sin(angle); expressed in the match frame
                lateral = scale * cfg.loop_sigma_direction
                depth = lateral / max(math.sin(angle), 1e-3)
                in_query = lateral**2 * (np.eye(3) - np.outer(d, d)) + depth**2 * np.outer(d, d)
                trans_cov = trans_cov + T[:3, :3].T @ in_query @ T[:3, :3]
        if metric:
            cov = np.zeros((6, 6))
            cov[:3, :3] = np.eye(3) * cfg.loop_sigma_rot**2
            cov[3:, 3:] = trans_cov
            noise = gtsam.noiseModel.Gaussian.Covariance(cov)
            factor = gtsam.BetweenFactorPose3(_key(q), _key(m), _pose3(T), self._robust(noise))
            gaussian = gtsam.BetweenFactorPose3(_key(q), _key(m), _pose3(T), noise)
        else:
            t = T[:3, 3] / np.linalg.norm(T[:3, 3])
            essential = gtsam.EssentialMatrix(gtsam.Rot3(T[:3, :3]), gtsam.Unit3(t))
            noise = gtsam.noiseModel.Diagonal.Sigmas(
                [cfg.loop_sigma_rot] * 3 + [cfg.loop_sigma_direction] * 2
            )
            factor = gtsam.EssentialMatrixConstraint(_key(q), _key(m), essential, self._robust(noise))
            gaussian = gtsam.EssentialMatrixConstraint(_key(q), _key(m), essential, noise)
        loop = _Loop(closure=closure, factor=factor, gaussian=gaussian, metric=metric, scale=scale)
        self._loops.append(loop)
        self._loop_pairs.add((q, m))
        self.stats["loops"] += 1
        self.stats["loops_metric"] += int(metric)
        self.stats["loops_triangulated"] += int(scale is not None)
        self._records.append(closure)
        if self._store is not None:
            self._store.append_loop(closure)
        self._activate([loop], [])
        self._refine()
        if cfg.outlier_guard == "gnc" and not self._consistent():
            self._run_gnc()
            self._refine()

    def _activate(self, add: Sequence[_Loop], remove: Sequence[_Loop]) -> None:
        graph = gtsam.NonlinearFactorGraph()
        for loop in add:
            graph.add(loop.factor)
        removed = [int(loop.isam_index) for loop in remove if loop.isam_index is not None]
        result = self._isam.update(graph, gtsam.Values(), removed)
        for loop, index in zip(add, result.getNewFactorsIndices(), strict=True):
            loop.active = True
            loop.isam_index = int(index)
        for loop in remove:
            loop.active = False
            loop.isam_index = None
        self._estimate = None

    def _refine(self) -> None:
        for _ in range(self.config.extra_isam2_updates):
            self._isam.update()
        self._estimate = None

    def _threshold(self, dim: int) -> float:
        """Return the inlier cost threshold ``0.5 * chi2.ppf(p, dim)`` on ``0.5 * |whitened residual|²``."""
        if dim not in self._thresholds:
            self._thresholds[dim] = 0.5 * float(chi2.ppf(self.config.gnc_inlier_probability, dim))
        return self._thresholds[dim]

    def _consistent(self) -> bool:
        """Return True if the guard's decision is evidently right at the current estimate, so GNC is not run.

        That is: every prior, odometry and new loop factor lies within its chi² inlier threshold, every loop
        GNC accepted within twice that (GNC's own boundary has slack) and every rejected loop outside it.
        """
        values = self._values()
        for factor in self._base_factors:
            if factor.error(values) > _GNC_SLACK * self._threshold(int(factor.dim())):
                return False
        for loop in self._loops:
            error = loop.gaussian.error(values)
            threshold = self._threshold(int(loop.gaussian.dim()))
            if loop.active and error > (_GNC_SLACK if loop.judged else 1.0) * threshold:
                return False
            if not loop.active and error <= threshold:
                return False
        return True

    def _run_gnc(self) -> None:
        """Classify every loop as inlier/outlier with GNC on the batch graph and sync iSAM2 with it."""
        if not self._loops:
            return
        graph = gtsam.NonlinearFactorGraph()
        for factor in self._base_factors:
            graph.add(factor)
        for loop in self._loops:
            graph.add(loop.gaussian)
        params = gtsam.GncLMParams()
        params.setLossType(gtsam.GncLossType.TLS)
        params.setKnownInliers(list(range(len(self._base_factors))))
        try:
            optimizer = gtsam.GncLMOptimizer(graph, self._values(), params)
            optimizer.setInlierCostThresholdsAtProbability(self.config.gnc_inlier_probability)
            optimizer.optimize()
            weights = np.asarray(optimizer.getWeights(), dtype=np.float64)
        except RuntimeError as exc:  # keep the current decision when GNC cannot run
            self.stats["gnc_failures"] += 1
            _LOG.warning("GNC failed (%s): keeping the current loop set", exc)
            return
        self.stats["gnc_runs"] += 1
        for loop in self._loops:
            loop.judged = True
        loop_weights = weights[len(self._base_factors) :]
        add = [lp for lp, w in zip(self._loops, loop_weights, strict=True) if w >= 0.5 and not lp.active]
        remove = [lp for lp, w in zip(self._loops, loop_weights, strict=True) if w < 0.5 and lp.active]
        if add or remove:
            _LOG.info("outlier guard: %d loops accepted, %d rejected", len(add), len(remove))
            self._activate(add, remove)
        self.stats["loops_rejected"] = sum(1 for lp in self._loops if not lp.active)

    # ------------------------------------------------------------------ results
    def _values(self) -> gtsam.Values:
        if self._estimate is None:
            self._estimate = self._isam.calculateEstimate()
        return self._estimate

    def estimate(self) -> dict[int, FloatArray]:
        """Return the optimised body poses ``T_map_body`` by keyframe id."""
        if not self._order:
            return {}
        values = self._values()
        return {kid: values.atPose3(_key(kid)).matrix() @ self._ext_inv for kid in self._order}

    def trajectory(self) -> list[StampedPose]:
        """Return the optimised keyframe poses sorted by stamp."""
        est = self.estimate()
        poses = [StampedPose(self._nodes[k].keyframe.stamp_ns, est[k]) for k in self._order]
        return sorted(poses, key=lambda p: p.stamp_ns)

    def odometry_trajectory(self) -> list[StampedPose]:
        """Return the raw odometry keyframe poses sorted by stamp."""
        poses = [StampedPose(n.keyframe.stamp_ns, np.asarray(n.keyframe.pose)) for n in self._nodes.values()]
        return sorted(poses, key=lambda p: p.stamp_ns)

    def odometry_edges(self) -> list[tuple[int, int]]:
        """Return the ``(previous, next)`` keyframe id pairs of the odometry chain."""
        return list(zip(self._order[:-1], self._order[1:], strict=True))

    def loop_edges(self) -> list[LoopEdge]:
        """Return every inserted loop closure with its current guard decision."""
        return [LoopEdge(lp.closure, lp.metric, lp.scale, lp.active) for lp in self._loops]


def write_tum(path: str | Path, stamps_ns: Sequence[int], poses: Sequence[npt.ArrayLike]) -> None:
    """Write a TUM trajectory file: one ``timestamp tx ty tz qx qy qz qw`` line per pose (seconds).

    Raises:
        ValueError: if the numbers of stamps and poses differ.
    """
    if len(stamps_ns) != len(poses):
        raise ValueError(f"{len(stamps_ns)} stamps but {len(poses)} poses: pass one stamp per pose")
    lines = []
    for stamp, pose in zip(stamps_ns, poses, strict=True):
        p = np.asarray(pose, dtype=np.float64)
        q = matrix_to_quaternion(p[:3, :3])
        sec, nsec = divmod(int(stamp), 1_000_000_000)
        t = p[:3, 3]
        lines.append(
            f"{sec}.{nsec:09d} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
        )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(lines), encoding="utf-8")
