"""Metric scale of scale-free loop closures, triangulated against the odometry baselines."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.posegraph.config import PoseGraphConfig
from loopgnn_ros.core.types import LoopClosure

__all__ = ["best_triangulation", "metric_loop", "triangulate_loop_scale"]

FloatArray = npt.NDArray[np.float64]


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


def best_triangulation(
    cfg: PoseGraphConfig,
    closure: LoopClosure,
    others: Iterable[LoopClosure],
    camera_delta: Callable[[int, int], FloatArray | None],
) -> tuple[float, float] | None:
    """Return ``(distance, ray angle in radians)`` of the best-conditioned triangulation, or None.

    ``others`` are the loops already in the graph; ``camera_delta(a, b)`` is the odometry ``T_ca_cb``, or
    None when the two keyframes' odometry cannot be compared (different sessions).
    """
    q, m = int(closure.query_id), int(closure.match_id)
    T1 = np.asarray(closure.T_query_match, dtype=np.float64)
    best: tuple[float, float] | None = None
    for c2 in others:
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
        T_q_q2 = camera_delta(q, q2)
        T_m_m2 = camera_delta(m, m2)
        if T_q_q2 is None or T_m_m2 is None:
            continue
        t_m_m2 = T_m_m2[:3, 3]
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


def metric_loop(
    cfg: PoseGraphConfig, T: FloatArray, scale: float, angle: float
) -> tuple[FloatArray, FloatArray]:
    """Return a scale-free loop ``T`` given the triangulated ``scale`` and its translation covariance.

    The direction's noise: lateral ``s * sigma_direction``, along the ray that over ``sin(angle)`` (the
    angle between the triangulated rays), added to ``loop_sigma_trans`` and expressed in the match frame.
    """
    out = np.asarray(T, dtype=np.float64).copy()
    d = out[:3, 3] / np.linalg.norm(out[:3, 3])
    out[:3, 3] = d * scale
    lateral = scale * cfg.loop_sigma_direction
    depth = lateral / max(math.sin(angle), 1e-3)
    in_query = lateral**2 * (np.eye(3) - np.outer(d, d)) + depth**2 * np.outer(d, d)
    trans_cov = np.eye(3) * cfg.loop_sigma_trans**2 + out[:3, :3].T @ in_query @ out[:3, :3]
    return out, trans_cov
