"""Settings of the pose graph and the choices of its robust kernel and outlier guard."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, is_valid_pose
from loopgnn_ros.core.settings import setting, validate

__all__ = ["OUTLIER_GUARDS", "ROBUST_KERNELS", "PoseGraphConfig"]

FloatArray = npt.NDArray[np.float64]

ROBUST_KERNELS: tuple[str, ...] = ("huber", "cauchy", "dcs", "none")
OUTLIER_GUARDS: tuple[str, ...] = ("gnc", "none")


def _positive(default: float, description: str) -> float:
    """Return a setting field of a positive finite number (a standard deviation or kernel width)."""
    return setting(default, description, low=0.0, high=math.inf, low_open=True, high_open=True)


@dataclass(frozen=True)
class PoseGraphConfig:
    """Settings of the pose graph; mirrored one-to-one by the ``pose_graph`` node parameters.

    Sigmas are standard deviations: rotations in radians, translations in metres, per factor.
    """

    robust_kernel: str = setting("huber", "robust kernel of loop factors", choices=ROBUST_KERNELS)
    robust_parameter: float = _positive(1.345, "kernel parameter in whitened units (huber/cauchy k, dcs phi)")
    odometry_sigma_rot: float = _positive(
        0.01, "odometry noise between consecutive keyframes, rotation (rad)"
    )
    odometry_sigma_trans: float = _positive(
        0.05, "odometry noise between consecutive keyframes, translation (m)"
    )
    use_keyframe_covariance: bool = setting(
        False, "odometry noise from the keyframes' covariance increment when valid"
    )
    prior_sigma_rot: float = _positive(1e-4, "prior on the first keyframe, rotation (rad)")
    prior_sigma_trans: float = _positive(1e-4, "prior on the first keyframe, translation (m)")
    loop_sigma_rot: float = _positive(0.02, "loop closure noise, rotation (rad)")
    loop_sigma_trans: float = _positive(0.1, "metric loop closure noise, translation (m)")
    loop_sigma_direction: float = _positive(
        0.05, "scale-free loop closure noise, translation direction (rad)"
    )
    outlier_guard: str = setting("gnc", "outlier guard on loop closures", choices=OUTLIER_GUARDS)
    gnc_inlier_probability: float = setting(
        0.99,
        "chi-square quantile of the per-loop inlier threshold",
        low=0.0,
        high=1.0,
        low_open=True,
        high_open=True,
    )
    guard_window: int = setting(
        30, "outlier guard: keyframes either side of a new loop's ends it checks and judges (0: all)", low=0
    )
    loop_redundancy_hops: int = setting(
        0,
        "a loop whose keyframes odometry and accepted loops already join within this many factors is "
        "kept in the file but not inserted (0: insert every loop)",
        low=0,
        high=16,
    )
    reduce_graph: bool = setting(
        False,
        "reduced pose graph: a keyframe a metric loop localises in a mapped place hangs from the variables "
        "already there instead of adding one, so the graph grows with the places, not with the time",
    )
    relinearize_threshold: float = setting(0.01, "iSAM2 relinearisation threshold", low=0.0)
    relinearize_skip: int = setting(1, "iSAM2: relinearise every this many updates", low=1)
    extra_isam2_updates: int = setting(2, "extra iSAM2 iterations after a loop changes the graph", low=0)
    scale_from_triangulation: bool = setting(
        True, "give scale-free loops metric scale by triangulating against odometry"
    )
    triangulation_window: int = setting(
        3, "neighbouring loops used for triangulation: max keyframe id distance", low=1
    )
    triangulation_min_angle_deg: float = setting(
        3.0, "minimum angle between the triangulated rays (deg)", low=0.0, high=180.0
    )
    triangulation_max_residual_ratio: float = setting(
        0.2, "max triangulation residual relative to the baseline", low=0.0
    )
    session_prior_sigma_rot: float = _positive(
        1.0, "loose prior anchoring a new odometry session until a loop joins it, rotation (rad)"
    )
    session_prior_sigma_trans: float = _positive(
        100.0, "loose prior anchoring a new odometry session until a loop joins it, translation (m)"
    )
    max_pending_loops: int = setting(256, "loop closures kept while waiting for their keyframes", low=0)
    body_t_camera: tuple[float, ...] = setting(
        tuple(float(v) for v in BODY_T_OPTICAL.ravel()),
        "camera extrinsic T_body_camera, rigid, row-major 4x4 (default: optical frame forward)",
    )

    def __post_init__(self) -> None:
        """Validate the settings."""
        validate(self)
        if len(self.body_t_camera) != 16 or not is_valid_pose(np.asarray(self.body_t_camera).reshape(4, 4)):
            raise ValueError("body_t_camera must be 16 row-major values of a rigid 4x4 transform")

    @property
    def extrinsic(self) -> FloatArray:
        """Return ``T_body_camera`` as a 4x4 matrix."""
        return np.asarray(self.body_t_camera, dtype=np.float64).reshape(4, 4)
