"""Fixtures of the data tests: small synthetic sequences and the bags written from them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.data.datasets import DatasetConfig, load_dataset_config


@dataclass(frozen=True)
class FakeFrame:
    stamp_ns: int
    image: np.ndarray
    gt_pose: np.ndarray
    odom_pose: np.ndarray
    odom_twist: np.ndarray


@dataclass(frozen=True)
class FakeSequence:
    """Stand-in for SynthSequence: random images on a circle of radius 3 m at 2 m/s."""

    name: str
    dataset: DatasetConfig
    seed: int
    split: str
    n_frames: int
    radius: float = 3.0
    speed: float = 2.0

    def frames(self) -> Iterator[FakeFrame]:
        rng = np.random.default_rng(self.seed)
        dt = 1.0 / self.dataset.frame_rate_hz
        omega = self.speed / self.radius
        for k in range(self.n_frames):
            t = k * dt
            angle = omega * t
            yaw = angle + np.pi / 2
            gt = make_pose(
                [self.radius * np.cos(angle), self.radius * np.sin(angle), 0.0],
                Rotation.from_euler("z", yaw).as_matrix(),
            )
            drift = make_pose([0.01 * t, 0.0, 0.0], Rotation.from_euler("z", 0.01 * t).as_matrix())
            odom = drift @ gt
            image = rng.integers(0, 255, (self.dataset.height, self.dataset.width, 3), dtype=np.uint8)
            yield FakeFrame(
                stamp_ns=1_700_000_000_000_000_000 + round(t * 1e9),
                image=image,
                gt_pose=gt,
                odom_pose=odom,
                odom_twist=np.array([self.speed, 0, 0, 0, 0, omega]),
            )


def make_test_sequence(preset: str, n_frames: int, seed: int = 0):  # noqa: ANN201
    """Return the real generator's sequence if it exists, else the fake one."""
    try:
        from loopgnn_ros.data.synth.generator import make_sequence
    except ImportError:
        config = load_dataset_config(preset)
        return FakeSequence(f"{preset}_fake", config, seed, "test", n_frames)
    return make_sequence(preset, seed=seed, n_frames=n_frames, split="test")


@pytest.fixture(scope="session")
def td2_bag(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    out = tmp_path_factory.mktemp("td2") / "td2_test.bag"
    report = write_synth_bag(make_test_sequence("td2", 80), out, progress=False)
    return report


@pytest.fixture(scope="session")
def nclt_bag(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    out = tmp_path_factory.mktemp("nclt") / "nclt_test"
    report = write_synth_bag(make_test_sequence("nclt", 60), out, progress=False)
    return report


@pytest.fixture()
def tmp_out(tmp_path: Path) -> Path:
    return tmp_path
