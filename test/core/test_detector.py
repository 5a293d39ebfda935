"""Tests of the LoopDetector on a point-cloud world (exact geometry) and on rendered synthetic frames."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from detector_world import INTRINSICS, World, circle_poses, keyframes
from threadpoolctl import threadpool_limits

from loopgnn_ros.core.detector import STAGES, DetectorConfig, LoopDetector, closure_covariance
from loopgnn_ros.core.geometry import camera_relative_pose, rotation_error_deg, translation_direction_error
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.scoring import VerifyAllScorer, VladScorer
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.store import MapStore, MapStoreError
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.data.labels import is_loop

CONFIG = DetectorConfig(
    scorer="xfeat-ransac", max_verifications=3, retrieval=RetrievalConfig(exclude_recent=10)
)
STEP_M = 0.8
LAP = round(2 * np.pi * 10.0 / STEP_M)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread() -> Iterator[None]:
    with threadpool_limits(1):  # threaded BLAS on a loaded 2-core machine is 30x slower on small products
        yield


@pytest.fixture(scope="module")
def world() -> World:
    return World.ring()


@pytest.fixture(scope="module")
def observations(world: World) -> tuple[list, list]:
    rng = np.random.default_rng(1)
    poses = circle_poses(laps=1.5, step_m=STEP_M)
    return poses, [world.observe(p, rng) for p in poses]


@pytest.fixture(scope="module")
def vocabulary(observations: tuple[list, list]) -> VladVocabulary:
    _, feats = observations
    return VladVocabulary.fit(
        [f.descriptors for f in feats[::6]], n_clusters=16, metric="cosine", extractor="xfeat"
    )


def _run(detector: LoopDetector, poses: list, feats: list, first: int = 0) -> list:
    return [detector.process_features(kf, f) for kf, f in zip(keyframes(poses, first), feats, strict=True)]


def test_finds_true_loops_and_no_false_ones(
    observations: tuple[list, list], vocabulary: VladVocabulary
) -> None:
    poses, feats = observations
    detector = LoopDetector(CONFIG, INTRINSICS, None, vocabulary, VerifyAllScorer())
    results = _run(detector, poses, feats)
    lap = LAP
    closures = [c for r in results for c in r.closures]
    assert closures, "no loop found on the second lap"
    for c in closures:
        assert c.query_id > c.match_id
        assert is_loop(poses[c.query_id], poses[c.match_id]), (c.query_id, c.match_id)
        truth = camera_relative_pose(poses[c.query_id], poses[c.match_id])
        assert rotation_error_deg(truth[:3, :3], c.T_query_match[:3, :3]) < 8.0
        if np.linalg.norm(truth[:3, 3]) > 0.3:
            assert translation_direction_error(truth[:3, 3], c.T_query_match[:3, 3]) < 0.5
        assert c.metric_scale is False
        assert c.inliers >= CONFIG.verification.min_matches
        np.testing.assert_allclose(c.covariance, closure_covariance(c.inliers))
    # every keyframe of the second lap (after the recent window) closes a loop
    looped = {c.query_id for c in closures}
    second_lap = set(range(lap + 2, len(poses)))
    assert len(looped & second_lap) >= 0.9 * len(second_lap)
    assert looped <= set(range(lap - 4, len(poses)))  # none on the first lap
    # a frame never matches itself, nor the recent window
    for r in results:
        assert all(c.match_id < r.keyframe_id - CONFIG.retrieval.exclude_recent for c in r.candidates)
        assert set(r.timings_ms) == set(STAGES)
        assert r.timings_ms["total"] >= r.timings_ms["verify"] >= 0.0
        verified = [c for c in r.candidates if c.verified]
        assert len(verified) <= CONFIG.max_verifications
    assert len(detector) == len(poses) == len(detector.store)
    assert len(detector.store.closures()) == len(closures)


def test_threaded_verification_gives_the_same_outcome(
    observations: tuple[list, list], vocabulary: VladVocabulary
) -> None:
    poses, feats = observations
    runs = {}
    for threads, stop in itertools.product((1, 3), (0, 1)):
        config = DetectorConfig(
            scorer="xfeat-ransac",
            max_verifications=4,
            stop_after_accepted=stop,
            retrieval=RetrievalConfig(exclude_recent=10),
            verification_threads=threads,
        )
        detector = LoopDetector(config, INTRINSICS, None, vocabulary, VerifyAllScorer())
        runs[threads, stop] = _run(detector, poses, feats)
        detector.close()
    # stopping at the first loop closure verifies fewer pairs, on one thread as on three
    verified = {key: sum(c.verified for r in run for c in r.candidates) for key, run in runs.items()}
    assert verified[1, 1] == verified[3, 1] < verified[1, 0] == verified[3, 0]
    for a, b in zip(runs[1, 1], runs[3, 1], strict=True):
        assert a.candidates == b.candidates and len(a.closures) <= 1
        assert [c.match_id for c in a.closures] == [c.match_id for c in b.closures]
    single, threaded = runs[1, 0], runs[3, 0]
    assert sum(len(r.closures) for r in single) > 10
    assert sum(sum(c.verified for c in r.candidates) > 1 for r in single) > 10  # keyframes with a pool job
    for a, b in zip(single, threaded, strict=True):
        assert a.candidates == b.candidates
        assert [(c.match_id, c.inliers) for c in a.closures] == [(c.match_id, c.inliers) for c in b.closures]
        for ca, cb in zip(a.closures, b.closures, strict=True):
            np.testing.assert_array_equal(ca.T_query_match, cb.T_query_match)
    with pytest.raises(ValueError, match="verification_threads"):
        DetectorConfig(verification_threads=0)


def test_vlad_scorer_threshold_limits_verification(
    observations: tuple[list, list], vocabulary: VladVocabulary
) -> None:
    poses, feats = observations
    config = DetectorConfig(scorer="vlad", score_threshold=1.01, retrieval=RetrievalConfig(exclude_recent=10))
    detector = LoopDetector(config, INTRINSICS, None, vocabulary, VladScorer())
    results = _run(detector, poses[:40], feats[:40])
    assert all(not c.verified for r in results for c in r.candidates)
    assert not any(r.closures for r in results)
    scored = [c for r in results for c in r.candidates]
    assert scored and all(0.0 <= c.score <= 1.0 for c in scored)
    assert all(c.score == pytest.approx(max(c.similarity, 0.0), abs=1e-5) for c in scored)


def test_restart_on_saved_map_finds_old_keyframes(
    tmp_path: Path, observations: tuple[list, list], vocabulary: VladVocabulary
) -> None:
    poses, feats = observations
    lap = LAP
    path = tmp_path / "map.db"
    first = LoopDetector(CONFIG, INTRINSICS, None, vocabulary, VerifyAllScorer(), MapStore(path))
    _run(first, poses[:lap], feats[:lap])
    first.store.close()

    store = MapStore(path, cache_size=4)
    second = LoopDetector(CONFIG, INTRINSICS, None, vocabulary, VerifyAllScorer(), store)
    assert len(second) == lap and second.next_id == lap
    results = _run(second, poses[lap : lap + 10], feats[lap : lap + 10], first=lap)
    matches = {c.match_id for r in results for c in r.closures}
    assert matches and max(matches) < lap  # loops to keyframes of the first run
    assert [r.keyframe_id for r in results] == list(range(lap, lap + 10))
    with pytest.raises(ValueError, match="next id"):
        second.process_features(keyframes(poses[:1], 3)[0], feats[0])
    store.close()

    other = VladVocabulary.fit(
        [f.descriptors for f in feats[1::5]], n_clusters=8, metric="cosine", extractor="xfeat"
    )
    with pytest.raises(MapStoreError, match="vocabulary_sha"):
        LoopDetector(CONFIG, INTRINSICS, None, other, VerifyAllScorer(), MapStore(path))


def test_rejects_mismatched_vocabulary(vocabulary: VladVocabulary) -> None:
    with pytest.raises(ValueError, match="fitted on"):
        LoopDetector(DetectorConfig(extractor="orb"), INTRINSICS, None, vocabulary, VerifyAllScorer())


def test_closure_limits(observations: tuple[list, list], vocabulary: VladVocabulary) -> None:
    poses, feats = observations
    config = DetectorConfig(
        scorer="xfeat-ransac",
        max_verifications=3,
        max_closures=1,
        max_rotation_deg=30.0,
        retrieval=RetrievalConfig(exclude_recent=10),
    )
    detector = LoopDetector(config, INTRINSICS, None, vocabulary, VerifyAllScorer())
    results = _run(detector, poses, feats)
    assert any(r.closures for r in results)
    for r in results:
        assert len(r.closures) <= 1
        accepted = [c for c in r.candidates if c.accepted]
        assert [c.match_id for c in accepted] == [c.match_id for c in r.closures]
        if r.closures:  # the kept one has the most inliers of the verified, accepted views
            assert r.closures[0].inliers >= max(c.inliers for c in r.closures)
    strict = LoopDetector(
        DetectorConfig(
            scorer="xfeat-ransac", max_rotation_deg=1.0, retrieval=RetrievalConfig(exclude_recent=10)
        ),
        INTRINSICS,
        None,
        vocabulary,
        VerifyAllScorer(),
    )
    # 78.5 keyframes a lap: every loop partner is at least 0.37 m (2.1 degrees of heading) away
    assert not any(r.closures for r in _run(strict, poses, feats))


class _OneShotScorer:
    """Scores the most similar candidate of its ``fire``-th call 1.0 and every other candidate 0."""

    name = "one-shot"
    needs_embedding = False

    def __init__(self, fire: int) -> None:
        self.fire, self.calls = fire, 0

    def embed(self, features: object) -> None:
        return None

    def score(self, embeddings: object, similarity: np.ndarray) -> np.ndarray:
        out = np.zeros(similarity.shape[0] - 1, np.float32)
        if self.calls == self.fire:
            out[int(np.argmax(similarity[0, 1:]))] = 1.0
        self.calls += 1
        return out


def test_sequence_guide_follows_a_revisit_the_scorer_misses(
    observations: tuple[list, list], vocabulary: VladVocabulary
) -> None:
    poses, feats = observations
    seed = LAP + 2  # keyframe k first retrieves at k = exclude_recent + 1, so it is call k - 11
    guide = SequenceGuideConfig(depth=2, width=3, min_inlier_ratio=0.5)

    def run(sequence: SequenceGuideConfig) -> list:
        # every RANSAC-accepted pair is published (the followed ones score 0, below the accept rule)
        config = DetectorConfig(
            max_verifications=3,
            min_verified_score=0.0,
            retrieval=RetrievalConfig(exclude_recent=10),
            sequence=sequence,
        )
        detector = LoopDetector(config, INTRINSICS, None, vocabulary, _OneShotScorer(seed - 11))
        return _run(detector, poses, feats)

    # without the guide only the one keyframe the scorer picked closes a loop
    alone = run(SequenceGuideConfig(depth=0))
    assert [r.keyframe_id for r in alone if r.closures] == [seed]
    # with it, the loop is followed through the rest of the second lap, and only true loops are found
    results = run(guide)
    assert results[seed].closures
    looped = {r.keyframe_id for r in results if r.closures}
    assert looped <= set(range(seed, len(poses)))
    assert len(looped) >= 0.9 * (len(poses) - seed)
    for r in results:
        for c in r.closures:
            assert is_loop(poses[c.query_id], poses[c.match_id]), (c.query_id, c.match_id)
        # every verified candidate the scorer did not pick continues a loop of the last 2 keyframes
        recent = [
            c.match_id for prev in results[max(0, r.keyframe_id - 2) : r.keyframe_id] for c in prev.closures
        ]
        for c in r.candidates:
            if c.verified and c.score < 0.5:
                assert any(abs(c.match_id - m) <= 3 for m in recent), (r.keyframe_id, c.match_id)
