"""The two-stage pipeline: the pipelined detector equals the sequential one; order, hand-off, stop."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pytest
from detector_world import INTRINSICS, World, circle_poses, keyframes
from threadpoolctl import threadpool_limits

from loopgnn_ros.core.detector import DetectionResult, DetectorConfig, LoopDetector
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.pipeline import Handoff, Pipeline
from loopgnn_ros.core.scoring import VerifyAllScorer
from loopgnn_ros.core.types import Features, Keyframe
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.nodes.work_queue import DropOldestQueue

CONFIG = DetectorConfig(
    scorer="xfeat-ransac", max_verifications=3, retrieval=RetrievalConfig(exclude_recent=10)
)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread() -> Iterator[None]:
    with threadpool_limits(1):
        yield


@dataclass
class LookupExtractor:
    """An "extractor" whose image is a frame index: it returns that frame's observed features."""

    features: Sequence[Features]
    name: str = "xfeat"
    descriptor_dim: int = 64
    metric: str = "cosine"

    def extract(self, image: np.ndarray) -> Features:
        time.sleep(0.002)  # give the other stage a chance to run beside this one
        return self.features[int(image[0, 0])]

    def extract_batch(self, images: Sequence[np.ndarray]) -> list[Features]:
        return [self.extract(image) for image in images]


@pytest.fixture(scope="module")
def drive() -> tuple[list[Keyframe], list[Features], VladVocabulary]:
    world = World.ring()
    rng = np.random.default_rng(1)
    poses = circle_poses(laps=1.5, step_m=0.8)
    feats = [world.observe(p, rng) for p in poses]
    vocabulary = VladVocabulary.fit(
        [f.descriptors for f in feats[::6]], n_clusters=16, metric="cosine", extractor="xfeat"
    )
    return keyframes(poses), feats, vocabulary


def _image(index: int) -> np.ndarray:
    return np.full((2, 2), index, dtype=np.int64)


def _pipelined(
    detector: LoopDetector, frames: list[Keyframe], *, pipelined: bool
) -> tuple[list[DetectionResult], int]:
    """Feed every frame through a Pipeline around ``detector``; return the results and the max hand-off."""
    source: DropOldestQueue[int] = DropOldestQueue(len(frames))
    results: list[DetectionResult] = []
    waiting = [0]
    extractor = detector.extractor
    assert extractor is not None

    def prepare(index: int) -> tuple[int, Features]:
        return index, extractor.extract(_image(index))

    def finish(item: tuple[int, Features]) -> None:
        index, features = item
        waiting[0] = max(waiting[0], len(pipeline.handoff))
        frame = frames[index]
        keyframe = Keyframe(detector.next_id, frame.stamp_ns, frame.pose)
        results.append(detector.process_features(keyframe, features))

    def on_error(exc: BaseException) -> bool:
        raise AssertionError(f"stage raised {exc!r}")

    pipeline = Pipeline(source, prepare, finish, on_error, pipelined=pipelined).start()
    for index in range(len(frames)):
        assert source.put(index)
    while len(results) < len(frames):
        time.sleep(0.01)
    assert pipeline.stop(timeout=10.0)
    assert pipeline.in_flight == 0
    return results, waiting[0]


def test_pipelined_detector_equals_the_sequential_one(
    drive: tuple[list[Keyframe], list[Features], VladVocabulary],
) -> None:
    frames, feats, vocabulary = drive
    extractor = LookupExtractor(feats)
    sequential = LoopDetector(CONFIG, INTRINSICS, extractor, vocabulary, VerifyAllScorer())
    reference = [sequential.process(kf, _image(i)) for i, kf in enumerate(frames)]
    runs = {}
    for pipelined in (False, True):
        detector = LoopDetector(CONFIG, INTRINSICS, extractor, vocabulary, VerifyAllScorer())
        runs[pipelined], waited = _pipelined(detector, frames, pipelined=pipelined)
        assert waited <= 1  # the hand-off holds at most one extracted keyframe
        assert [kf.id for kf in detector.store.keyframes()] == list(range(len(frames)))
        assert [kf.stamp_ns for kf in detector.store.keyframes()] == [f.stamp_ns for f in frames]
        assert len(detector.store.closures()) == sum(len(r.closures) for r in reference)
    assert sum(len(r.closures) for r in reference) > 10
    for run in runs.values():
        assert [r.keyframe_id for r in run] == [r.keyframe_id for r in reference]
        for a, b in zip(reference, run, strict=True):
            assert a.candidates == b.candidates
            assert [(c.query_id, c.match_id, c.inliers) for c in a.closures] == [
                (c.query_id, c.match_id, c.inliers) for c in b.closures
            ]
            for ca, cb in zip(a.closures, b.closures, strict=True):
                np.testing.assert_array_equal(ca.T_query_match, cb.T_query_match)


def test_order_backpressure_skips_errors_and_stop_finishes_what_was_taken() -> None:
    source: DropOldestQueue[int] = DropOldestQueue(100)
    finished: list[int] = []
    errors: list[str] = []
    gate = threading.Event()

    def prepare(i: int) -> int | None:
        if i == 3:
            return None  # skipped, e.g. an undecodable image
        if i == 5:
            raise ValueError("bad item")
        return i

    def finish(i: int) -> None:
        gate.wait(5.0)
        finished.append(i)

    def on_error(exc: BaseException) -> bool:
        errors.append(str(exc))
        return True

    pipeline = Pipeline(source, prepare, finish, on_error).start()
    for i in range(10):
        source.put(i)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and len(source) > 7:
        time.sleep(0.01)
    time.sleep(0.3)
    # finish is blocked on item 0: the prepare stage holds item 2 with item 1 in the full hand-off
    assert finished == [] and len(pipeline.handoff) == 1 and pipeline.in_flight == 3 and len(source) == 7
    stop = threading.Thread(target=pipeline.stop)
    stop.start()
    gate.set()
    stop.join(10.0)
    assert finished == [0, 1, 2] and pipeline.in_flight == 0 and len(source) == 7  # none taken after stop

    gate.set()
    finished.clear()
    pipeline = Pipeline(source, prepare, finish, on_error).start()
    while len(source):
        time.sleep(0.01)
    assert pipeline.stop()
    assert finished == [4, 6, 7, 8, 9] and errors == ["bad item"]


def test_handoff_bounds() -> None:
    handoff: Handoff[int] = Handoff(1)
    assert handoff.put(1, timeout=0.0)
    assert not handoff.put(2, timeout=0.05)  # full: the producer waits, nothing is dropped
    assert handoff.get(timeout=0.0) == 1
    assert handoff.get(timeout=0.05) is None
    with pytest.raises(ValueError, match="hand-off size"):
        Handoff(0)
