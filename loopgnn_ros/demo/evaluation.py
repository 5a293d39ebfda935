"""Score a live demo run against the bag's ground truth: loop closures and ATE."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.demo.session import LiveRun

__all__ = ["Evaluation", "ate_m", "evaluate_run", "ground_truth_poses", "nearest_poses"]

_LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


def ground_truth_poses(bag: Path, dataset: str = "td2") -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Return ``(stamps [N], poses [N x 4 x 4])`` of the dataset's ground-truth topic in a bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    import msg_adapters as ma
    from loopgnn_ros.data.datasets import load_dataset_config

    topic = load_dataset_config(dataset).topics.ground_truth
    stamps: list[int] = []
    poses: list[FloatArray] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            stamps.append(ma.stamp_to_ns(msg.header.stamp))
            poses.append(ma.pose_msg_to_matrix(msg.pose.pose))
    if not stamps:
        raise ValueError(f"{bag} has no ground truth on {topic}")
    order = np.argsort(stamps)
    return np.asarray(stamps, dtype=np.int64)[order], np.asarray(poses)[order]


def nearest_poses(stamps: npt.NDArray[np.int64], poses: FloatArray, query: Sequence[int]) -> FloatArray:
    """Return the pose whose stamp is nearest to each query stamp."""
    q = np.asarray(query, dtype=np.int64)
    idx = np.clip(np.searchsorted(stamps, q), 1, len(stamps) - 1)
    left = np.abs(q - stamps[idx - 1]) <= np.abs(stamps[idx] - q)
    return poses[np.where(left, idx - 1, idx)]


def _trajectory(stamps: Sequence[int], poses: FloatArray) -> Any:
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(
        poses_se3=[np.asarray(p, dtype=np.float64) for p in poses],
        timestamps=np.asarray(stamps, dtype=np.float64) / 1e9,
    )


def ate_m(reference: FloatArray, estimate: FloatArray, stamps: Sequence[int]) -> tuple[float, FloatArray]:
    """Return the ATE RMSE (m) of ``estimate`` SE(3)-aligned to ``reference``, and the aligned poses."""
    from evo.core import metrics

    ref = _trajectory(stamps, reference)
    est = _trajectory(stamps, estimate)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse)), np.asarray(est.poses_se3)


@dataclass(frozen=True)
class Evaluation:
    """Scores of a live run against ground truth."""

    ids: list[int]
    stamps: list[int]
    gt: FloatArray
    odometry: FloatArray
    optimized: FloatArray
    odometry_aligned: FloatArray
    optimized_aligned: FloatArray
    true_closure: list[bool]
    ate_odometry_m: float
    ate_optimized_m: float


def evaluate_run(live: LiveRun, bag: Path, dataset: str = "td2") -> Evaluation:
    """Score a live run: closures against ground truth, ATE of odometry and of the optimised path.

    Raises:
        ValueError: if no keyframes were received or the optimised path is missing.
    """
    from loopgnn_ros.data.labels import is_loop

    if not live.keyframes:
        raise ValueError("no keyframes were received from the detector")
    ids = sorted(live.keyframes)
    stamps = [live.keyframes[i][0] for i in ids]
    odometry = np.asarray([live.keyframes[i][1] for i in ids])
    gt_stamps, gt_poses = ground_truth_poses(bag, dataset)
    gt = nearest_poses(gt_stamps, gt_poses, stamps)
    by_stamp = dict(live.path)
    optimized = np.asarray([by_stamp.get(s, live.keyframes[i][1]) for i, s in zip(ids, stamps, strict=True)])
    missing = sum(1 for s in stamps if s not in by_stamp)
    if missing:
        _LOG.warning(
            "%d of %d keyframes are missing from the optimised path: odometry used", missing, len(ids)
        )
    index = {kf: k for k, kf in enumerate(ids)}
    truth = [
        bool(
            c.query_id in index
            and c.match_id in index
            and is_loop(gt[index[c.query_id]], gt[index[c.match_id]])
        )
        for c in live.closures
    ]
    ate_odo, odo_aligned = ate_m(gt, odometry, stamps)
    ate_opt, opt_aligned = ate_m(gt, optimized, stamps)
    return Evaluation(ids, stamps, gt, odometry, optimized, odo_aligned, opt_aligned, truth, ate_odo, ate_opt)
