"""Fixtures of the data tests: small sequences of the real synthetic generator and bags written from them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from loopgnn_ros.data.datasets import DatasetConfig
from loopgnn_ros.data.synth.bagwriter import SynthBagReport, write_synth_bag
from loopgnn_ros.data.synth.generator import make_sequence

TD2_FRAMES = 30
NCLT_FRAMES = 24


@dataclass
class RecordedSequence:
    """A generator sequence that remembers stamps, poses and the first image of what it rendered."""

    inner: Any
    stamps: list[int] = field(default_factory=list)
    gt: list[np.ndarray] = field(default_factory=list)
    odom: list[np.ndarray] = field(default_factory=list)
    first_image: np.ndarray | None = None

    def __getattr__(self, name: str) -> Any:
        """Delegate what the recorder does not track (seed, split, aliasing, ...) to the sequence."""
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def name(self) -> str:
        return str(self.inner.name)

    @property
    def dataset(self) -> DatasetConfig:
        return self.inner.dataset  # type: ignore[no-any-return]

    @property
    def n_frames(self) -> int:
        return int(self.inner.n_frames)

    def frames(self) -> Iterator[Any]:
        self.stamps.clear()
        self.gt.clear()
        self.odom.clear()
        for frame in self.inner.frames():
            if not self.stamps:
                self.first_image = frame.image.copy()
            self.stamps.append(int(frame.stamp_ns))
            self.gt.append(frame.gt_pose)
            self.odom.append(frame.odom_pose)
            yield frame


@dataclass(frozen=True)
class WrittenBag:
    report: SynthBagReport
    sequence: RecordedSequence

    def __getattr__(self, name: str) -> Any:
        return getattr(self.report, name)


@pytest.fixture(scope="session")
def td2_sequence() -> RecordedSequence:
    return RecordedSequence(make_sequence("td2", seed=0, n_frames=TD2_FRAMES, split="test"))


@pytest.fixture(scope="session")
def nclt_sequence() -> RecordedSequence:
    return RecordedSequence(make_sequence("nclt", seed=0, n_frames=NCLT_FRAMES, split="test"))


@pytest.fixture(scope="session")
def td2_bag(tmp_path_factory: pytest.TempPathFactory, td2_sequence: RecordedSequence) -> WrittenBag:
    out = tmp_path_factory.mktemp("td2") / "td2_test.bag"
    return WrittenBag(write_synth_bag(td2_sequence, out, progress=False), td2_sequence)


@pytest.fixture(scope="session")
def nclt_bag(tmp_path_factory: pytest.TempPathFactory, nclt_sequence: RecordedSequence) -> WrittenBag:
    out = tmp_path_factory.mktemp("nclt") / "nclt_test"
    return WrittenBag(write_synth_bag(nclt_sequence, out, progress=False), nclt_sequence)
