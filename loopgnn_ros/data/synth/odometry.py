"""Odometry that drifts like a visual-inertial front-end, and body twists.

The true per-frame motion (planar increments in the gravity-aligned heading frame, plus the heading
change) is integrated with a scale error, a slowly varying yaw-rate bias and white noise. Roll and pitch
stay observable (gravity), so they only get white noise; height drifts with the scale error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from loopgnn_ros.data.synth.trajectory import smooth_noise

__all__ = ["DriftModel", "body_twists", "simulate_odometry"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DriftModel:
    """Error model of the simulated odometry.

    Attributes:
        scale_error: range of the (random-signed) translation scale error, as fractions.
        yaw_bias_deg_s: range of the magnitude of the constant yaw-rate bias.
        yaw_bias_walk_deg_s: amplitude of the slow variation of the yaw-rate bias.
        yaw_noise_deg: white heading-increment noise per frame.
        translation_noise: white translation noise per frame, as a fraction of the step (plus 2 mm).
        tilt_noise_deg: white roll/pitch noise.
    """

    scale_error: tuple[float, float] = (0.01, 0.03)
    yaw_bias_deg_s: tuple[float, float] = (0.08, 0.18)
    yaw_bias_walk_deg_s: float = 0.03
    yaw_noise_deg: float = 0.05
    translation_noise: float = 0.01
    tilt_noise_deg: float = 0.1


def _yaw_pitch_roll(rotations: F64) -> F64:
    return np.asarray(Rotation.from_matrix(rotations).as_euler("ZYX"), np.float64)


def simulate_odometry(
    gt_poses: F64, frame_rate_hz: float, rng: np.random.Generator, model: DriftModel
) -> F64:
    """Return drifting ``[N x 4 x 4]`` ``T_odom_body`` poses for ground truth ``T_world_body`` poses.

    The odometry frame starts at the first body pose with zero heading and position (roll and pitch kept).
    """
    n = len(gt_poses)
    dt = 1.0 / frame_rate_hz
    ypr = _yaw_pitch_roll(gt_poses[:, :3, :3])
    yaw = np.unwrap(ypr[:, 0])
    pos = gt_poses[:, :3, 3]
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dp = np.diff(pos, axis=0)
    local = np.stack([c * dp[:, 0] + s * dp[:, 1], -s * dp[:, 0] + c * dp[:, 1], dp[:, 2]], axis=1)
    scale = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(*model.scale_error)
    bias = np.radians(rng.choice([-1.0, 1.0]) * rng.uniform(*model.yaw_bias_deg_s))
    times = np.arange(max(n - 1, 0)) * dt
    bias_t = bias + np.radians(model.yaw_bias_walk_deg_s) * smooth_noise(rng, times, 60.0)
    dyaw = np.diff(yaw) + bias_t * dt + np.radians(model.yaw_noise_deg) * rng.standard_normal(n - 1)
    step = np.linalg.norm(local[:, :2], axis=1, keepdims=True)
    noisy = local * scale + (model.translation_noise * step + 0.002) * rng.standard_normal((n - 1, 3)) * [
        1.0,
        1.0,
        0.3,
    ]
    yaw_odom = np.concatenate([[0.0], np.cumsum(dyaw)])
    co, so = np.cos(yaw_odom[:-1]), np.sin(yaw_odom[:-1])
    world_steps = np.stack(
        [co * noisy[:, 0] - so * noisy[:, 1], so * noisy[:, 0] + co * noisy[:, 1], noisy[:, 2]], axis=1
    )
    pos_odom = np.vstack([np.zeros((1, 3)), np.cumsum(world_steps, axis=0)])
    pos_odom[:, 2] += pos[0, 2]
    tilt = np.radians(model.tilt_noise_deg) * rng.standard_normal((n, 2))
    euler = np.stack([yaw_odom, ypr[:, 1] + tilt[:, 0], ypr[:, 2] + tilt[:, 1]], axis=1)
    odom = np.tile(np.eye(4), (n, 1, 1))
    odom[:, :3, :3] = Rotation.from_euler("ZYX", euler).as_matrix()
    odom[:, :3, 3] = pos_odom
    return odom


def body_twists(poses: F64, frame_rate_hz: float) -> F64:
    """Return ``[N x 6]`` body-frame twists (vx, vy, vz, wx, wy, wz) by forward differences of ``poses``."""
    n = len(poses)
    twists = np.zeros((n, 6))
    if n < 2:
        return twists
    rot = poses[:, :3, :3]
    dp = np.diff(poses[:, :3, 3], axis=0)
    twists[:-1, :3] = np.einsum("nji,nj->ni", rot[:-1], dp) * frame_rate_hz
    rel = np.einsum("nji,njk->nik", rot[:-1], rot[1:])
    twists[:-1, 3:] = Rotation.from_matrix(rel).as_rotvec() * frame_rate_hz
    twists[-1] = twists[-2]
    return twists
