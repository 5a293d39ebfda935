"""Demo settings and inputs: node parameters and the cached synthetic td2 bag."""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "DEMO_DETECTOR",
    "default_cache",
    "demo_sequence",
    "detector_params",
    "pose_graph_available",
    "pose_graph_params",
    "synth_bag",
]

_LOG = logging.getLogger(__name__)


def detector_params(
    dataset: str = "td2", overrides: Mapping[str, bool | int | float | str] | None = None
) -> dict[str, bool | int | float | str]:
    """Return the detector parameters for a dataset's topics and camera (plus overrides)."""
    from scipy.spatial.transform import Rotation

    from loopgnn_ros.data.datasets import load_dataset_config

    cfg = load_dataset_config(dataset)
    rpy = Rotation.from_matrix(cfg.body_t_camera[:3, :3]).as_euler("xyz", degrees=True)
    params: dict[str, bool | int | float | str] = {
        "use_sim_time": True,
        "image_topic": cfg.topics.image,
        "camera_info_topic": cfg.topics.camera_info,
        "odometry_topic": cfg.topics.odometry,
        "valid_rows": cfg.valid_rows if cfg.valid_rows < cfg.height else 0,
        "keyframe_distance_m": cfg.keyframe_distance_m,
        "pairing_tolerance_s": cfg.pairing_tolerance_ns / 1e9,
        "retrieval.retrieval_ratio": cfg.retrieval_ratio,
        "body_t_camera.x": float(cfg.body_t_camera[0, 3]),
        "body_t_camera.y": float(cfg.body_t_camera[1, 3]),
        "body_t_camera.z": float(cfg.body_t_camera[2, 3]),
        "body_t_camera.roll_deg": float(rpy[0]),
        "body_t_camera.pitch_deg": float(rpy[1]),
        "body_t_camera.yaw_deg": float(rpy[2]),
        "num_threads": 1,
    }
    params.update(overrides or {})
    return params


def pose_graph_params(**overrides: bool | int | float | str) -> dict[str, bool | int | float | str]:
    """Return the pose_graph parameters of a live session (plus overrides)."""
    params: dict[str, bool | int | float | str] = {"use_sim_time": True}
    params.update(overrides)
    return params


def pose_graph_available() -> bool:
    """Return True if POSEGRAPH's node is built (not the placeholder)."""
    node_file = Path(__file__).resolve().parents[1] / "nodes" / "pose_graph_node.py"
    return node_file.is_file() and "not built yet" not in node_file.read_text(encoding="utf-8")


def demo_sequence(
    *, seed: int, laps: float, frame_rate_hz: float = 2.0, lap_length_m: float | None = None
) -> Any:
    """Return the demo's synthetic sequence: ``laps`` laps of the td2 figure-8, camera at ``frame_rate_hz``.

    The camera rate is lowered from the preset's 10 Hz so that a few laps render and run within minutes
    (frames are then about 2 m apart, every frame a keyframe); ``lap_length_m`` shortens the course.
    """
    from dataclasses import replace

    from loopgnn_ros.data.datasets import load_dataset_config
    from loopgnn_ros.data.synth.generator import PRESETS, SynthSequence

    config = replace(load_dataset_config("td2"), frame_rate_hz=frame_rate_hz)
    preset = PRESETS["td2"]
    if lap_length_m is not None:
        preset = replace(preset, motion=replace(preset.motion, lap_length_m=lap_length_m))
    lap_s = preset.motion.lap_length_m / preset.motion.mean_speed
    n_frames = round(laps * lap_s * frame_rate_hz)
    return SynthSequence(
        name=f"demo_td2_{seed:04d}",
        dataset=config,
        seed=int(seed),
        split="test",
        n_frames=n_frames,
        trajectory=preset.trajectory,
        preset=preset,
    )


def synth_bag(
    cache: Path, *, seed: int, laps: float, frame_rate_hz: float = 2.0, lap_length_m: float | None = None
) -> Path:
    """Return a cached synthetic td2 bag (ROS 1) of the demo sequence, writing it on first use."""
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    lap_tag = "" if lap_length_m is None else f"_lap{lap_length_m:g}"
    path = cache / f"demo_td2_seed{seed}_laps{laps:g}_{frame_rate_hz:g}hz{lap_tag}.bag"
    if path.exists():
        _LOG.info("reusing the cached synthetic bag %s", path)
        return path
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f".partial_{os.getpid()}_{path.name}"
    if tmp.exists():
        tmp.unlink()
    sequence = demo_sequence(seed=seed, laps=laps, frame_rate_hz=frame_rate_hz, lap_length_m=lap_length_m)
    _LOG.info("writing a synthetic td2 bag (%d frames, %g laps) to %s", sequence.n_frames, laps, path)
    report = write_synth_bag(sequence, tmp, fmt="ros1")
    Path(report.path).rename(path)
    return path


def default_cache() -> Path:
    """Return ~/.cache/loopgnn_ros if writable, else demo_output/cache."""
    home = Path(os.environ.get("HOME", "/root")) / ".cache" / "loopgnn_ros"
    try:
        home.mkdir(parents=True, exist_ok=True)
        return home
    except OSError:
        return Path("demo_output") / "cache"


#: demo settings: the loop definition's rotation limit, the nearest verified view only, a strict
#: inlier ratio, and fewer keypoints / verifications to fit the time budget on a shared CPU
DEMO_DETECTOR: dict[str, bool | int | float | str] = {
    "verification.min_inlier_ratio": 0.88,
    "max_rotation_deg": 30.0,
    "max_closures": 1,
    "max_verifications": 5,
    "max_keypoints": 1024,
    "queue_size": 64,
}
