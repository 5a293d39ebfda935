"""Reduced pose graph: revisits of mapped places merge into the variables already there.

With ``reduce_graph`` on, a keyframe does not get a variable of its own at once. It hangs from an *anchor*
variable by a fixed *offset* (``X_k = X_anchor · T_anchor_k``) with the offset's covariance: the odometry
from the previous keyframe composed onto that keyframe's attachment. When the next keyframe arrives, the
graph settles the keyframe (:meth:`~loopgnn_ros.core.posegraph.PoseGraph.settle`):

- **merged**: a loop closure of the keyframe that the guard accepts, or that the graph already implies
  within its chi² threshold, localises it in the map; it stays attached, now to the anchor of the loop's
  match, through the loop (``T_B_k = T_B_m · T_k_m⁻¹``) fused with the odometry's prediction
  (:func:`fuse`), and the chain goes on from there;
- **a new variable** otherwise (exploration, or no loop to trust): a ``BetweenFactorPose3`` from its anchor
  with the offset as measurement and the offset's covariance, the odometry factor of a reduced graph.

A loop closure between attached keyframes enters as a factor between their anchors
(``T_A_B = T_A_q · T_q_m · T_B_m⁻¹``, covariance propagated to first order), so the number of variables
grows with the places mapped, not with the time spent in them: Johannsson et al., "Temporally scalable
visual SLAM using a reduced pose graph" (ICRA 2013), and RTAB-Map's ``Mem/ReduceGraph``. What a merge gives
up: the accepted loop is baked into the chain (a later rejection of it by the guard does not undo the
merge), repeated loops between places already joined are dropped rather than averaged, and a scale-free
loop that triangulation could not make metric takes its length from the current estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt

__all__ = ["Attachment", "GraphReduction", "compose_covariance", "fuse", "merge_attachment"]

FloatArray = npt.NDArray[np.float64]

_JITTER = 1e-12  # keeps a propagated covariance positive definite


def _adjoint(T: FloatArray) -> FloatArray:
    return np.asarray(gtsam.Pose3(np.asarray(T, dtype=np.float64)).AdjointMap(), dtype=np.float64)


def _symmetric(cov: FloatArray) -> FloatArray:
    out = 0.5 * (cov + cov.T)
    return np.asarray(out + np.eye(6) * _JITTER, dtype=np.float64)


def compose_covariance(cov_a: FloatArray, T_b: FloatArray, cov_b: FloatArray) -> FloatArray:
    """Return the covariance of ``T_a · T_b`` from those of its parts (gtsam's right tangent, rot then trans).

    ``Σ = Ad(T_b⁻¹) Σ_a Ad(T_b⁻¹)ᵀ + Σ_b``, to first order.
    """
    ad = _adjoint(np.asarray(np.linalg.inv(T_b), dtype=np.float64))
    return _symmetric(ad @ cov_a @ ad.T + cov_b)


@dataclass(frozen=True)
class Attachment:
    """Where a keyframe's camera pose hangs in a reduced graph: ``X_k = X_anchor · offset``."""

    anchor: int  # keyframe id of a variable
    offset: FloatArray  # T_anchor_camera_k
    covariance: FloatArray  # of the offset, 6x6, gtsam's right tangent


def merge_attachment(match: Attachment, T_query_match: FloatArray, loop_cov: FloatArray) -> Attachment:
    """Return the attachment of a query localised by a metric loop to a keyframe attached as ``match``.

    ``T_B_q = T_B_m · T_q_m⁻¹``; ``Σ = Ad(T_q_m)(Σ_m + Σ_loop)Ad(T_q_m)ᵀ``.
    """
    T = np.asarray(T_query_match, dtype=np.float64)
    ad = _adjoint(T)
    cov = ad @ (match.covariance + loop_cov) @ ad.T
    return Attachment(match.anchor, match.offset @ np.linalg.inv(T), _symmetric(cov))


def fuse(first: Attachment, offset: FloatArray, covariance: FloatArray) -> Attachment:
    """Return ``first`` fused with another estimate of the same offset (same anchor): covariance intersection.

    The odometry's prediction of a keyframe and the loop that settles it are correlated through the chain of
    earlier merges, so the fusion must not grow more confident with every merge (a Kalman update would, and
    the chain would then follow the odometry's drift): covariance intersection with equal weights,
    ``δ = (Σ₁⁻¹ + Σ₂⁻¹)⁻¹ Σ₂⁻¹ Log(T₁⁻¹ T₂)``, ``T = T₁ Exp(δ)``, ``Σ = 2 (Σ₁⁻¹ + Σ₂⁻¹)⁻¹``: one Gauss-Newton
    step, and two equally certain estimates keep their certainty.
    """
    info_1, info_2 = np.linalg.inv(first.covariance), np.linalg.inv(_symmetric(covariance))
    cov = np.linalg.inv(info_1 + info_2)
    gap = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(first.offset) @ offset)), dtype=np.float64)
    step = gtsam.Pose3.Expmap(cov @ info_2 @ gap).matrix()
    return Attachment(first.anchor, np.asarray(first.offset @ step, dtype=np.float64), _symmetric(2.0 * cov))


class GraphReduction:
    """The attachments of the keyframes that have no variable, and the one keyframe not yet settled."""

    def __init__(self) -> None:
        self._attached: dict[int, Attachment] = {}
        self.undecided: int | None = None
        self.merged = 0  # keyframes settled into an existing place
        self.variables = 0  # keyframes settled as a variable of their own

    def is_variable(self, keyframe_id: int) -> bool:
        """Return True if the keyframe has a variable of its own (or is unknown here)."""
        return int(keyframe_id) not in self._attached

    def attachment(self, keyframe_id: int) -> Attachment:
        """Return how a keyframe hangs in the graph; a variable hangs from itself, exactly."""
        kid = int(keyframe_id)
        found = self._attached.get(kid)
        return found if found is not None else Attachment(kid, np.eye(4), np.zeros((6, 6)))

    def extend(self, prev_id: int, keyframe_id: int, delta: FloatArray, step_cov: FloatArray) -> Attachment:
        """Attach a new keyframe by the odometry ``delta`` (covariance ``step_cov``) from the previous one."""
        prev = self.attachment(prev_id)
        att = Attachment(
            prev.anchor, prev.offset @ delta, compose_covariance(prev.covariance, delta, step_cov)
        )
        self._attached[int(keyframe_id)] = att
        self.undecided = int(keyframe_id)
        return att

    def merge(self, keyframe_id: int, attachment: Attachment) -> None:
        """Settle the undecided keyframe into an existing place."""
        self._attached[int(keyframe_id)] = attachment
        self.undecided = None
        self.merged += 1

    def promote(self, keyframe_id: int) -> Attachment:
        """Settle the undecided keyframe as a variable; return the attachment its odometry factor encodes."""
        att = self._attached.pop(int(keyframe_id))
        self.undecided = None
        self.variables += 1
        return att

    def between(
        self, query_id: int, match_id: int, T_query_match: FloatArray, loop_cov: FloatArray
    ) -> tuple[int, int, FloatArray, FloatArray]:
        """Return a metric loop as a measurement between the anchors: ``(A, B, T_A_B, covariance)``.

        ``T_A_B = T_A_q · T_q_m · T_B_m⁻¹`` with
        ``Σ = Ad(T_B_m T_q_m⁻¹) Σ_q Ad(·)ᵀ + Ad(T_B_m)(Σ_loop + Σ_m)Ad(T_B_m)ᵀ``.
        """
        q, m = self.attachment(query_id), self.attachment(match_id)
        T = np.asarray(T_query_match, dtype=np.float64)
        measured = q.offset @ T @ np.linalg.inv(m.offset)
        ad_q = _adjoint(m.offset @ np.linalg.inv(T))
        ad_m = _adjoint(m.offset)
        cov = ad_q @ q.covariance @ ad_q.T + ad_m @ (loop_cov + m.covariance) @ ad_m.T
        return q.anchor, m.anchor, measured, _symmetric(cov)
