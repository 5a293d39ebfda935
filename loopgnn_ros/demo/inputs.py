"""Demo inputs: the shipped parameter files the nodes start with and the cached synthetic td2 bag."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

__all__ = [
    "camera_rate_hz",
    "default_cache",
    "demo_sequence",
    "params_file",
    "pose_graph_available",
    "synth_bag",
]

_LOG = logging.getLogger(__name__)


def params_file(name: str) -> Path:
    """Return the shipped parameter file ``config/<name>.yaml`` (``td2``, ``nclt``, ``demo``, ...).

    Raises:
        FileNotFoundError: if there is no such file.
    """
    from loopgnn_ros.data.datasets import config_dir

    path = config_dir() / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no parameter file {path}: run `python -m loopgnn_ros.nodes.param_files`")
    return path


def pose_graph_available() -> bool:
    """Return True if POSEGRAPH's node is built (not the placeholder)."""
    node_file = Path(__file__).resolve().parents[1] / "nodes" / "pose_graph_node.py"
    return node_file.is_file() and "not built yet" not in node_file.read_text(encoding="utf-8")


def camera_rate_hz() -> float:
    """Return TD2's camera rate (10 Hz), the demo's default."""
    from loopgnn_ros.data.datasets import load_dataset_config

    return float(load_dataset_config("td2").frame_rate_hz)


def demo_sequence(
    *, seed: int, laps: float, frame_rate_hz: float = 10.0, lap_length_m: float | None = None
) -> Any:
    """Return the demo's synthetic sequence: ``laps`` laps of the td2 figure-8, camera at ``frame_rate_hz``.

    At TD2's 10 Hz frames are 0.4 m apart and every other one is a keyframe (``keyframe_distance_m``
    0.5 m); ``lap_length_m`` shortens the course.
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
    cache: Path, *, seed: int, laps: float, frame_rate_hz: float = 10.0, lap_length_m: float | None = None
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
    """Return the default cache (``data.cache.default_cache_dir``) if writable, else demo_output/cache."""
    from loopgnn_ros.data.cache import default_cache_dir

    home = default_cache_dir()
    try:
        home.mkdir(parents=True, exist_ok=True)
        return home
    except OSError:
        return Path("demo_output") / "cache"
