"""A point-cloud world seen by a pinhole camera: exact keypoints and descriptors for detector tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, invert, make_pose
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe

INTRINSICS = CameraIntrinsics(fx=256.0, fy=256.0, cx=256.0, cy=256.0, width=512, height=512)


@dataclass(frozen=True)
class World:
    points: np.ndarray  # [P x 3]
    descriptors: np.ndarray  # [P x 64] unit

    @classmethod
    def ring(cls, radius: float = 10.0, n_points: int = 6000, seed: int = 0) -> World:
        rng = np.random.default_rng(seed)
        angle = rng.uniform(0, 2 * np.pi, n_points)
        r = radius + rng.choice([-1, 1], n_points) * rng.uniform(2.0, 4.0, n_points)
        z = rng.uniform(-1.0, 3.0, n_points)
        pts = np.stack([r * np.cos(angle), r * np.sin(angle), z], axis=1)
        desc = rng.normal(size=(n_points, 64)).astype(np.float32)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        return cls(pts, desc)

    def observe(self, T_world_body: np.ndarray, rng: np.random.Generator, max_depth: float = 6.0) -> Features:
        cam = T_world_body @ BODY_T_OPTICAL
        p = (invert(cam) @ np.c_[self.points, np.ones(len(self.points))].T).T[:, :3]
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = INTRINSICS.fx * p[:, 0] / z + INTRINSICS.cx
            v = INTRINSICS.fy * p[:, 1] / z + INTRINSICS.cy
        keep = (z > 0.5) & (z < max_depth) & (u >= 0) & (u < 512) & (v >= 0) & (v < 512)
        idx = np.flatnonzero(keep)
        kp = np.stack([u[idx], v[idx]], axis=1) + rng.normal(0, 0.3, (len(idx), 2))
        desc = self.descriptors[idx] + rng.normal(0, 0.02, (len(idx), 64)).astype(np.float32)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        return Features(
            keypoints=kp.astype(np.float32),
            descriptors=desc.astype(np.float32),
            scores=np.ones(len(idx), np.float32),
            image_size=(512, 512),
        )


def circle_poses(radius: float = 10.0, laps: float = 2.0, step_m: float = 0.5) -> list[np.ndarray]:
    """Return body poses every ``step_m`` along a circle, heading along the tangent (counter-clockwise)."""
    n = round(laps * 2 * np.pi * radius / step_m)
    poses = []
    for i in range(n):
        a = i * step_m / radius
        yaw = a + np.pi / 2
        poses.append(
            make_pose([radius * np.cos(a), radius * np.sin(a), 0.0], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
        )
    return poses


def keyframes(poses: list[np.ndarray], first_id: int = 0) -> list[Keyframe]:
    return [
        Keyframe(first_id + i, 1_000_000_000 + (first_id + i) * 100_000_000, p) for i, p in enumerate(poses)
    ]
