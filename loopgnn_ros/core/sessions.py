"""Odometry discontinuities: when a front-end resets, a new odometry session begins.

Visual-inertial front-ends (OpenVINS, VINS-Fusion) re-initialise after tracking loss and their pose jumps to
a new, unrelated frame. Like RTAB-Map, loopgnn_ros then starts a new *session*: the detector tags keyframes
with it, and the pose graph starts a new chain of odometry factors without a factor across the jump
(:mod:`loopgnn_ros.core.posegraph.sessions`). A reset is one of:

* a jump: the motion between two consecutive odometry messages is faster than ``max_speed_mps`` or turns
  faster than ``max_turn_rate_dps`` (over at least ``min_interval_s``, so that jitter of close stamps is no
  reset);
* a covariance reset: the position variance falls by more than ``covariance_drop`` times at once (a filter
  re-initialised to its small start covariance);
* a new frame: ``frame_id`` or ``child_frame_id`` changes;
* an explicit :meth:`SessionTracker.force` (the clock jumped back: a bag replayed in a loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.settings import setting, validate

__all__ = ["SessionConfig", "SessionTracker"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SessionConfig:
    """When the odometry counts as reset (mirrored one-to-one as ROS parameters, prefix ``session.``)."""

    max_speed_mps: float = setting(
        30.0, "odometry faster than this between two messages is a reset (m/s; 0 = never)", low=0.0
    )
    max_turn_rate_dps: float = setting(
        720.0, "odometry turning faster than this is a reset (deg/s; 0 = never)", low=0.0
    )
    min_interval_s: float = setting(
        0.05, "speeds are measured over at least this time (s), against stamp jitter", low=0.0, high=60.0
    )
    covariance_drop: float = setting(
        1000.0, "position variance falling by this factor at once is a reset (0 = never)", low=0.0
    )

    def __post_init__(self) -> None:
        validate(self)


def _rotation_deg(a: FloatArray, b: FloatArray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def _position_variance(covariance: FloatArray | None) -> float:
    if covariance is None:
        return 0.0
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)):
        return 0.0
    return float(np.trace(c[:3, :3]))


class SessionTracker:
    """Follow an odometry stream and count its sessions (0 for the first).

    Args:
        config: the reset rule.
        session: the session to start in (e.g. the last one of a reloaded map).
    """

    def __init__(self, config: SessionConfig | None = None, session: int = 0) -> None:
        self.config = config or SessionConfig()
        self.session = int(session)
        self.last_reason = ""
        self._last: tuple[int, FloatArray, float, str] | None = None  # stamp, pose, variance, frames
        self._forced = False

    def force(self, reason: str) -> None:
        """Start a new session at the next message (e.g. the clock jumped back)."""
        self._forced = True
        self.last_reason = reason

    def observe(
        self, stamp_ns: int, pose: npt.ArrayLike, covariance: npt.ArrayLike | None = None, frames: str = ""
    ) -> bool:
        """Take one odometry message; return True if it starts a new session (``session`` is incremented).

        ``frames`` identifies the message's frames (e.g. ``"odom>base_link"``). A message stamped at or
        before the previous one is ignored (the out-of-order rule drops it), unless :meth:`force` was called.
        """
        if self._last is not None and int(stamp_ns) <= self._last[0] and not self._forced:
            return False
        p = np.asarray(pose, dtype=np.float64)
        variance = _position_variance(None if covariance is None else np.asarray(covariance))
        reason = self._reset_reason(int(stamp_ns), p, variance, frames)
        self._last = (int(stamp_ns), p, variance, frames)
        if reason:
            self.session += 1
            self.last_reason = reason
            self._forced = False
            return True
        return False

    def _reset_reason(self, stamp: int, pose: FloatArray, variance: float, frames: str) -> str:
        if self._forced:
            return self.last_reason or "forced"
        if self._last is None:
            return ""
        last_stamp, last_pose, last_variance, last_frames = self._last
        cfg = self.config
        if frames != last_frames:
            return f"frames changed from {last_frames!r} to {frames!r}"
        if cfg.covariance_drop > 0 and variance > 0 and last_variance > cfg.covariance_drop * variance:
            return f"position variance fell from {last_variance:.3g} to {variance:.3g}"
        dt = max((stamp - last_stamp) * 1e-9, cfg.min_interval_s)
        step = float(np.linalg.norm(pose[:3, 3] - last_pose[:3, 3]))
        if cfg.max_speed_mps > 0 and step > cfg.max_speed_mps * dt:
            return f"jump of {step:.2f} m in {dt:.3f} s"
        turn = _rotation_deg(last_pose, pose)
        if cfg.max_turn_rate_dps > 0 and turn > cfg.max_turn_rate_dps * dt:
            return f"turn of {turn:.1f} deg in {dt:.3f} s"
        return ""
