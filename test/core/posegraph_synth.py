"""Synthetic two-lap circle with drifting odometry for the pose-graph tests (helper, not a test file)."""

from __future__ import annotations

import numpy as np

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, camera_relative_pose, invert, make_pose
from loopgnn_ros.core.types import Keyframe, LoopClosure


def yaw_pose(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return make_pose([x, y, 0.0], np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


def circle_world(
    n_per_lap: int = 60, radius: float = 5.0, lap2_radius: float = 5.6
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Return (gt [N x 4 x 4], odom [N x 4 x 4], stamps) over two laps; lap 2 on a wider circle."""
    gt = []
    for lap, r in enumerate((radius, lap2_radius)):
        for i in range(n_per_lap):
            a = 2 * np.pi * (i + 0.5 * lap) / n_per_lap
            gt.append(yaw_pose(r * np.sin(a), radius - r * np.cos(a), a))
    gt_arr = np.array(gt)
    odom = [gt_arr[0]]
    for k in range(1, len(gt_arr)):
        delta = invert(gt_arr[k - 1]) @ gt_arr[k]
        drift = yaw_pose(delta[0, 3] * 1.06, delta[1, 3] * 1.06, np.arctan2(delta[1, 0], delta[0, 0]) + 0.006)
        odom.append(odom[-1] @ drift)
    stamps = [1_000_000_000 + k * 100_000_000 for k in range(len(gt_arr))]
    return gt_arr, np.array(odom), stamps


def keyframes(odom: np.ndarray, stamps: list[int]) -> list[Keyframe]:
    return [Keyframe(id=k, stamp_ns=stamps[k], pose=odom[k]) for k in range(len(odom))]


def loops(
    gt: np.ndarray,
    stamps: list[int],
    n_per_lap: int,
    *,
    metric: bool,
    every: int = 3,
    ext: np.ndarray = BODY_T_OPTICAL,
) -> list[LoopClosure]:
    out = []
    for q in range(n_per_lap, len(gt), every):
        d = np.linalg.norm(gt[:n_per_lap, :2, 3] - gt[q, :2, 3], axis=1)
        m = int(np.argmin(d))
        T = camera_relative_pose(gt[q], gt[m], ext)
        if not metric:
            T[:3, 3] /= np.linalg.norm(T[:3, 3])
        out.append(
            LoopClosure(
                query_id=q,
                match_id=m,
                query_stamp_ns=stamps[q],
                match_stamp_ns=stamps[m],
                T_query_match=T,
                metric_scale=metric,
            )
        )
    return out


def ate(gt: np.ndarray, est: dict[int, np.ndarray] | np.ndarray) -> float:
    """Return the RMS position error in the shared frame (no alignment: the first pose is fixed)."""
    poses = np.array([est[k] for k in range(len(gt))]) if isinstance(est, dict) else est
    return float(np.sqrt(np.mean(np.sum((poses[:, :3, 3] - gt[:, :3, 3]) ** 2, axis=1))))


def revisit_world(n_per_lap: int = 30, aside: float = 0.0, radius: float = 5.0) -> np.ndarray:
    """Return [2n x 4 x 4] body poses of two laps with identical odometry; lap 2 ``aside`` m to the left."""
    lap = [
        yaw_pose(radius * np.sin(a), radius - radius * np.cos(a), a)
        for a in 2 * np.pi * np.arange(n_per_lap) / n_per_lap
    ]
    return np.array(lap + [p @ make_pose([0.0, aside, 0.0]) for p in lap])


def arbitrary_direction_loops(
    poses: np.ndarray, n_per_lap: int, *, every: int = 3, seed: int = 0, ext: np.ndarray = BODY_T_OPTICAL
) -> list[LoopClosure]:
    """Return scale-free loops lap 2 -> lap 1 with the true rotation and a random unit translation direction.

    Between cameras that (nearly) coincide, an essential matrix's direction is not defined: any is possible.
    """
    rng = np.random.default_rng(seed)
    out = []
    for q in range(n_per_lap, len(poses), every):
        m = q - n_per_lap
        T = camera_relative_pose(poses[q], poses[m], ext)
        d = rng.normal(size=3)
        T[:3, 3] = d / np.linalg.norm(d)
        out.append(
            LoopClosure(
                query_id=q,
                match_id=m,
                query_stamp_ns=1_000_000_000 + q * 100_000_000,
                match_stamp_ns=1_000_000_000 + m * 100_000_000,
                T_query_match=T,
                metric_scale=False,
            )
        )
    return out
