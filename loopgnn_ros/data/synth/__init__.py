"""Synthetic TD2/NCLT-style worlds: seeded layouts, z-buffered rendering, trajectories, drifting odometry."""

from loopgnn_ros.data.synth.generator import (
    PRESETS,
    SPLITS,
    SynthFrame,
    SynthPreset,
    SynthSequence,
    benchmark_render,
    make_sequence,
)
from loopgnn_ros.data.synth.trajectory import TRAJECTORIES

__all__ = [
    "PRESETS",
    "SPLITS",
    "TRAJECTORIES",
    "SynthFrame",
    "SynthPreset",
    "SynthSequence",
    "benchmark_render",
    "make_sequence",
]
