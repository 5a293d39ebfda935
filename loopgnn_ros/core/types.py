"""Plain data types shared by every stage of the pipeline.

Conventions used everywhere in ``loopgnn_ros``:

* timestamps are integer nanoseconds (``stamp_ns``);
* poses are 4x4 ``float64`` homogeneous matrices ``T_frame_body`` (body expressed in frame);
* images are ``uint8`` numpy arrays, ``H x W x 3`` RGB or ``H x W`` mono (``uint16`` mono allowed);
* keypoints are ``N x 2`` ``float32`` pixel coordinates ``(x, y)`` in the image the extractor saw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = [
    "CameraIntrinsics",
    "Features",
    "Keyframe",
    "LoopClosure",
    "StampedPose",
]

FloatArray = npt.NDArray[np.float64]


def _identity() -> FloatArray:
    return np.eye(4, dtype=np.float64)


def _zero_cov() -> FloatArray:
    return np.zeros((6, 6), dtype=np.float64)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an undistorted (rectified) camera."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def matrix(self) -> FloatArray:
        """Return the 3x3 calibration matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """Return the intrinsics of the same camera after resizing the image to ``width x height``."""
        sx = width / self.width
        sy = height / self.height
        return CameraIntrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
            width=width,
            height=height,
        )


@dataclass(frozen=True)
class StampedPose:
    """A pose at a time: ``pose`` is ``T_frame_body`` (4x4), covariance is 6x6 (x y z roll pitch yaw)."""

    stamp_ns: int
    pose: FloatArray = field(default_factory=_identity)
    covariance: FloatArray = field(default_factory=_zero_cov)


@dataclass(frozen=True)
class Features:
    """Local features of one image.

    Attributes:
        keypoints: ``[N x 2]`` float32 pixel coordinates in the extractor's input image.
        descriptors: ``[N x D]`` float32 (deep, SIFT) or uint8 (ORB, packed binary).
        scores: ``[N]`` float32 detector confidences.
        image_size: ``(width, height)`` of the image the keypoints refer to.
    """

    keypoints: npt.NDArray[np.float32]
    descriptors: npt.NDArray[np.float32] | npt.NDArray[np.uint8]
    scores: npt.NDArray[np.float32]
    image_size: tuple[int, int]

    def __len__(self) -> int:
        """Return the number of keypoints."""
        return int(self.keypoints.shape[0])


@dataclass(frozen=True)
class Keyframe:
    """A keyframe: identity, time, odometry pose (``T_odom_body``) and odometry session.

    ``session`` counts the odometry's discontinuities (resets, a new frame, a clock jumping back): poses
    of different sessions are in unrelated odometry frames (:mod:`loopgnn_ros.core.sessions`).
    """

    id: int
    stamp_ns: int
    pose: FloatArray = field(default_factory=_identity)
    covariance: FloatArray = field(default_factory=_zero_cov)
    session: int = 0


@dataclass(frozen=True)
class LoopClosure:
    """A verified loop between a query keyframe and an earlier one.

    ``T_query_match`` maps points from the match camera frame into the query camera frame
    (``p_query = T_query_match @ p_match``). When ``metric_scale`` is false its translation is
    a unit direction only and must be used as such.
    """

    query_id: int
    match_id: int
    query_stamp_ns: int
    match_stamp_ns: int
    T_query_match: FloatArray = field(default_factory=_identity)
    metric_scale: bool = False
    covariance: FloatArray = field(default_factory=_zero_cov)
    score: float = 0.0
    inlier_ratio: float = 0.0
    inliers: int = 0
