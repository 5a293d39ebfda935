"""Settings of the pose graph and the choices of its robust kernel and outlier guard."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import BODY_T_OPTICAL, is_valid_pose

__all__ = ["OUTLIER_GUARDS", "ROBUST_KERNELS", "PoseGraphConfig"]

FloatArray = npt.NDArray[np.float64]

ROBUST_KERNELS: tuple[str, ...] = ("huber", "cauchy", "dcs", "none")
OUTLIER_GUARDS: tuple[str, ...] = ("gnc", "none")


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
