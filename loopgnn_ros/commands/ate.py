"""``loopgnn ate``: score a trajectory (TUM) against ground truth (TUM file or a dataset bag) with evo.

The estimate is associated to the reference by stamp, aligned by SE(3) (Umeyama, no scale: the odometry
and the pose graph are metric) and scored by the RMSE of the position error (evo's APE, translation part).
``--plot FILE`` draws both trajectories, top view.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["AteResult", "add_arguments", "ate", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ate options to ``parser``."""
    parser.add_argument(
        "trajectory", type=Path, help="estimated trajectory, TUM (e.g. pose_graph_trajectory.tum)"
    )
    parser.add_argument(
        "--ground-truth", type=Path, required=True, help="reference: a TUM file, or a bag with ground truth"
    )
    parser.add_argument(
        "--dataset", default=None, help="td2 | nclt: the bag's ground-truth topic (default: detect)"
    )
    parser.add_argument(
        "--max-diff", type=float, default=0.01, help="largest stamp difference to associate (s)"
    )
    parser.add_argument(
        "--plot", type=Path, default=None, help="write a top-view plot of both trajectories here"
    )


class AteResult:
    """ATE of one estimate: RMSE, the number of associated poses and the aligned trajectories."""

    def __init__(self, rmse_m: float, matched: int, reference: Any, estimate: Any) -> None:
        self.rmse_m = rmse_m
        self.matched = matched
        self.reference = reference
        self.estimate = estimate


def _read_tum(path: Path) -> Any:
    from evo.tools import file_interface

    if not path.is_file():
        raise FileNotFoundError(f"no trajectory file {path}")
    try:
        return file_interface.read_tum_trajectory_file(str(path))
    except Exception as exc:  # evo's FileInterfaceException and numpy's parse errors
        raise ValueError(f"{path} is not a TUM trajectory (timestamp tx ty tz qx qy qz qw): {exc}") from exc


def _reference(path: Path, dataset: str | None) -> Any:
    if path.suffix in (".tum", ".txt"):
        return _read_tum(path)
    from evo.core.trajectory import PoseTrajectory3D

    from loopgnn_ros.data.bags import bag_topics, detect_dataset
    from loopgnn_ros.demo.evaluation import ground_truth_poses

    name = dataset or detect_dataset(bag_topics(path)).name
    stamps, poses = ground_truth_poses(path, name)
    return PoseTrajectory3D(poses_se3=list(poses), timestamps=stamps.astype(float) / 1e9)


def ate(
    trajectory: Path, ground_truth: Path, *, dataset: str | None = None, max_diff_s: float = 0.01
) -> AteResult:
    """Return the ATE of ``trajectory`` against ``ground_truth`` (SE(3)-aligned, evo).

    Raises:
        FileNotFoundError: if a file does not exist.
        ValueError: if a file cannot be read or no stamps associate.
    """
    import copy

    from evo.core import metrics, sync

    est = _read_tum(trajectory)
    ref = _reference(ground_truth, dataset)
    try:
        ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff_s)
    except sync.SyncException as exc:
        raise ValueError(
            f"no stamps of {trajectory} match {ground_truth} within {max_diff_s} s: {exc}"
        ) from exc
    aligned = copy.deepcopy(est)
    aligned.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    return AteResult(float(ape.get_statistic(metrics.StatisticsType.rmse)), ref.num_poses, ref, aligned)


def _plot(result: AteResult, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    ref, est = result.reference.positions_xyz, result.estimate.positions_xyz
    ax.plot(ref[:, 0], ref[:, 1], "k-", label="ground truth")
    ax.plot(est[:, 0], est[:, 1], "r-", label=f"estimate (ATE {result.rmse_m:.3f} m)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    """Print the ATE (and write the plot); return 0."""
    result = ate(args.trajectory, args.ground_truth, dataset=args.dataset, max_diff_s=args.max_diff)
    sys.stdout.write(
        f"ATE {result.rmse_m:.3f} m (RMSE, SE(3)-aligned) over {result.matched} poses of {args.trajectory}\n"
    )
    if args.plot is not None:
        _plot(result, args.plot, f"{args.trajectory.name} vs {args.ground_truth.name}")
        sys.stdout.write(f"plot: {args.plot}\n")
    return 0
