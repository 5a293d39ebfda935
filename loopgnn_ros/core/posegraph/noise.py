"""gtsam keys, poses and noise models of the pose graph: odometry, robust kernels, loop factors."""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.posegraph.config import PoseGraphConfig
from loopgnn_ros.core.types import Keyframe

__all__ = [
    "FREE_TRANSLATION_SIGMA",
    "MIN_DIRECTION_BASELINE",
    "between_factors",
    "covariance_valid",
    "key",
    "loop_covariance",
    "loop_factors",
    "odometry_noise",
    "pose3",
    "robust",
    "ros_to_gtsam_cov",
]

FloatArray = npt.NDArray[np.float64]

#: a scale-free loop whose cameras lie closer than this (m) in the estimate enters as rotation alone: the
#: direction of so short a baseline is noise, and gtsam's direction Jacobian grows as 1/baseline (at 0.1 mm
#: the system is indeterminate, at exactly 0 it is NaN)
MIN_DIRECTION_BASELINE = 0.05
#: translation sigma (m) of a rotation-only loop: its translation carries no information (whitened Jacobian
#: 1e-3 per metre), yet the factor is a plain full-rank BetweenFactorPose3 with no singularity anywhere
FREE_TRANSLATION_SIGMA = 1e3


def pose3(matrix: FloatArray) -> gtsam.Pose3:
    """Return a 4x4 matrix as a gtsam ``Pose3``."""
    return gtsam.Pose3(np.asarray(matrix, dtype=np.float64))


def key(keyframe_id: int) -> int:
    """Return the gtsam key of a keyframe's camera pose."""
    return int(gtsam.symbol("x", int(keyframe_id)))


def covariance_valid(cov: FloatArray) -> bool:
    """Return True for a finite, symmetric, positive definite 6x6 covariance."""
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T, atol=1e-9):
        return False
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return False
    return bool(np.min(np.diag(c)) > 1e-12)


def ros_to_gtsam_cov(cov: FloatArray) -> FloatArray:
    """Reorder a ROS (x y z roll pitch yaw) covariance to gtsam's Pose3 tangent order (rot, trans)."""
    order = [3, 4, 5, 0, 1, 2]
    return np.asarray(cov, dtype=np.float64)[np.ix_(order, order)]


def odometry_noise(cfg: PoseGraphConfig, prev: Keyframe, cur: Keyframe, ext_inv: FloatArray) -> Any:
    """Return the camera-frame noise of the odometry factor between two keyframes.

    From the difference of the keyframes' covariances when enabled and valid, else the configured sigmas;
    ``ext_inv`` is ``T_camera_body``.
    """
    cov_b: FloatArray | None = None
    if cfg.use_keyframe_covariance and covariance_valid(prev.covariance) and covariance_valid(cur.covariance):
        delta = ros_to_gtsam_cov(cur.covariance) - ros_to_gtsam_cov(prev.covariance)
        if covariance_valid(delta):
            cov_b = delta
    if cov_b is None:
        sig = [cfg.odometry_sigma_rot] * 3 + [cfg.odometry_sigma_trans] * 3
        cov_b = np.diag(np.square(sig))
    # body-frame delta noise -> camera-frame delta noise: xi_c = Ad(E^-1) xi_b
    ad = pose3(ext_inv).AdjointMap()
    cov_c = ad @ cov_b @ ad.T
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov_c + cov_c.T))


def robust(cfg: PoseGraphConfig, base: Any) -> Any:
    """Wrap a noise model in the configured robust kernel (unchanged for ``none``)."""
    kernel = cfg.robust_kernel
    if kernel == "none":
        return base
    est = gtsam.noiseModel.mEstimator
    kernels: dict[str, Any] = {"huber": est.Huber, "cauchy": est.Cauchy, "dcs": est.DCS}
    m = kernels[kernel].Create(cfg.robust_parameter)
    return gtsam.noiseModel.Robust.Create(m, base)


def loop_covariance(
    cfg: PoseGraphConfig, trans_cov: FloatArray, *, rotation_only: bool = False
) -> FloatArray:
    """Return the 6x6 covariance (rotation, translation) of a metric or rotation-only loop measurement."""
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * cfg.loop_sigma_rot**2
    cov[3:, 3:] = np.eye(3) * FREE_TRANSLATION_SIGMA**2 if rotation_only else trans_cov
    return cov


def between_factors(cfg: PoseGraphConfig, a: int, b: int, T: FloatArray, cov: FloatArray) -> tuple[Any, Any]:
    """Return a ``BetweenFactorPose3`` on gtsam keys ``a -> b`` with the robust kernel and without it."""
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=np.float64))
    measured = pose3(T)
    factor = gtsam.BetweenFactorPose3(a, b, measured, robust(cfg, noise))
    return factor, gtsam.BetweenFactorPose3(a, b, measured, noise)


def loop_factors(
    cfg: PoseGraphConfig,
    q: int,
    m: int,
    T: FloatArray,
    *,
    metric: bool,
    trans_cov: FloatArray,
    rotation_only: bool = False,
) -> tuple[Any, Any]:
    """Return the loop factor ``q -> m`` with the robust kernel and the same factor without it.

    A metric loop is a ``BetweenFactorPose3`` (translation covariance ``trans_cov``), a scale-free one an
    ``EssentialMatrixConstraint`` on rotation and translation direction, a ``rotation_only`` one (scale-free
    between coincident cameras) a ``BetweenFactorPose3`` on the rotation with a free, zero translation.
    """
    if rotation_only:
        sigmas = [cfg.loop_sigma_rot] * 3 + [FREE_TRANSLATION_SIGMA] * 3
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=np.float64))
        measured = gtsam.Pose3(gtsam.Rot3(T[:3, :3]), np.zeros(3))
        rotation = gtsam.BetweenFactorPose3(key(q), key(m), measured, robust(cfg, noise))
        return rotation, gtsam.BetweenFactorPose3(key(q), key(m), measured, noise)
    if metric:
        return between_factors(cfg, key(q), key(m), T, loop_covariance(cfg, trans_cov))
    t = T[:3, 3] / np.linalg.norm(T[:3, 3])
    essential = gtsam.EssentialMatrix(gtsam.Rot3(T[:3, :3]), gtsam.Unit3(t))
    noise = gtsam.noiseModel.Diagonal.Sigmas([cfg.loop_sigma_rot] * 3 + [cfg.loop_sigma_direction] * 2)
    factor: Any = gtsam.EssentialMatrixConstraint(key(q), key(m), essential, robust(cfg, noise))
    return factor, gtsam.EssentialMatrixConstraint(key(q), key(m), essential, noise)
