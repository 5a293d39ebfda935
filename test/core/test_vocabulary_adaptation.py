"""Live vocabulary adaptation: refit, switch, map rows and restart lose or duplicate nothing."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core import vocabulary_adaptation
from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
from loopgnn_ros.core.map_schema import MapStoreError
from loopgnn_ros.core.projection import VladProjection
from loopgnn_ros.core.scoring import create_scorer
from loopgnn_ros.core.store import MapStore
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.core.vlad import VladVocabulary, vocabulary_sha
from loopgnn_ros.core.vocabulary_adaptation import VocabularyConfig

DIM, PLACES, PER_PLACE = 32, 6, 40
INTRINSICS = CameraIntrinsics(fx=100.0, fy=100.0, cx=64.0, cy=64.0, width=128, height=128)


def _unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float32)


# the scene: each place shows its own words (descriptor clusters) the generic vocabulary does not know
_RNG = np.random.default_rng(7)
_WORDS = _unit(_RNG.normal(size=(PLACES, PER_PLACE // 4, DIM)))


def _features(i: int) -> Features:
    rng = np.random.default_rng(1000 + i)
    words = _WORDS[i % PLACES]
    descriptors = _unit(np.repeat(words, 12, axis=0) + 0.15 * rng.normal(size=(len(words) * 12, DIM)))
    n = len(descriptors)
    keypoints = rng.uniform(0, 127, size=(n, 2)).astype(np.float32)
    return Features(keypoints, descriptors, np.ones(n, np.float32), (128, 128))


def _generic_vocabulary() -> VladVocabulary:
    """A vocabulary fitted elsewhere (other descriptors), with a 16-D PCA like the shipped one's."""
    rng = np.random.default_rng(3)
    other = [_unit(rng.normal(size=(200, DIM))) for _ in range(40)]
    vocab = VladVocabulary.fit(other, n_clusters=8, metric="cosine", extractor="xfeat", seed=0)
    return vocab.with_projection(VladProjection.fit(vocab.encode_batch(other), 16))


def _detector(adapt_after: int, *, background: bool, store: MapStore | None = None) -> LoopDetector:
    config = DetectorConfig(
        scorer="vlad",
        accept_unverified=True,
        vocabulary=VocabularyConfig(adapt_after=adapt_after, background=background),
    )
    return LoopDetector(config, INTRINSICS, None, _generic_vocabulary(), create_scorer("vlad"), store)


def _feed(detector: LoopDetector, ids: range) -> None:
    for i in ids:
        detector.process_features(Keyframe(i, (i + 1) * 10**8, np.eye(4)), _features(i))


def _assert_rows_are(detector: LoopDetector, vocabulary: VladVocabulary, n: int) -> None:
    """Every keyframe is in the index and the map once, with its row encoded by ``vocabulary``."""
    ids = detector.index.ids
    np.testing.assert_array_equal(ids, np.arange(n))
    expected = np.vstack([vocabulary.encode(_features(i).descriptors) for i in range(n)])
    np.testing.assert_allclose(detector.index.descriptors(ids.tolist()), expected, atol=2e-3)
    stored = list(detector.store.vlad_descriptors())
    assert [kid for kid, _, _ in stored] == list(range(n))
    np.testing.assert_allclose(np.vstack([row for _, _, row in stored]), expected, atol=1e-6)


def test_vocabulary_bytes_round_trip_and_corruption() -> None:
    vocab = _generic_vocabulary()
    back = VladVocabulary.from_bytes(vocab.to_bytes())
    np.testing.assert_array_equal(back.centers, vocab.centers)
    assert back.projection is not None and vocab.projection is not None
    np.testing.assert_array_equal(back.projection.components, vocab.projection.components)
    with pytest.raises(ValueError, match=r"corrupt|not a loopgnn"):
        VladVocabulary.from_bytes(vocab.to_bytes()[:200], "the test's bytes")


def test_at_once_switch_reencodes_every_keyframe() -> None:
    detector = _detector(30, background=False)
    generic = detector.vocabulary
    _feed(detector, range(29))
    assert detector.vocabulary_state == "waiting"
    _feed(detector, range(29, 30))
    assert detector.vocabulary_state == "adapted"
    adapted = detector.vocabulary
    assert vocabulary_sha(adapted) != vocabulary_sha(generic)
    assert adapted.projection is not None and adapted.projection.dim == 16  # 30 rows > 16: refitted
    assert detector.store.metadata()["vocabulary_sha"] == vocabulary_sha(adapted)
    _feed(detector, range(30, 40))
    _assert_rows_are(detector, adapted, 40)
    # retrieval runs on the adapted rows: a revisit finds its place
    result = detector.process_features(Keyframe(40, 41 * 10**8, np.eye(4)), _features(40))
    best = max(result.candidates, key=lambda c: c.similarity)
    assert best.match_id % PLACES == 40 % PLACES


def test_background_switch_keeps_answering_and_survives_a_restart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    release = threading.Event()
    started = threading.Event()
    refit = vocabulary_adaptation.refit_vocabulary

    def slow_refit(*args: object, **kwargs: object) -> vocabulary_adaptation.AdaptedVocabulary:
        started.set()
        assert release.wait(30)
        return refit(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr("loopgnn_ros.core.detector.refit_vocabulary", slow_refit)
    path = tmp_path / "map.db"
    store = MapStore(path)
    detector = _detector(25, background=True, store=store)
    generic_sha = vocabulary_sha(detector.vocabulary)
    _feed(detector, range(25))
    assert started.wait(30)
    assert detector.vocabulary_state == "fitting"
    _feed(detector, range(25, 33))  # answered from the old vocabulary meanwhile
    assert vocabulary_sha(detector.vocabulary) == generic_sha
    release.set()
    assert detector.finish_adaptation()
    adapted = detector.vocabulary
    _feed(detector, range(33, 36))
    _assert_rows_are(detector, adapted, 36)  # the 8 keyframes added during the refit were re-encoded
    detector.close()
    store.close()

    reopened = _detector(25, background=True, store=MapStore(path))
    assert reopened.vocabulary_state == "adapted"
    assert vocabulary_sha(reopened.vocabulary) == vocabulary_sha(adapted)
    assert reopened.next_id == 36
    _feed(reopened, range(36, 38))
    _assert_rows_are(reopened, adapted, 38)
    reopened.close()
    reopened.store.close()


def test_a_map_adapted_from_another_vocabulary_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    detector = _detector(20, background=False, store=MapStore(path))
    _feed(detector, range(20))
    assert detector.vocabulary_state == "adapted"
    detector.store.close()
    config = DetectorConfig(scorer="vlad", accept_unverified=True)
    other = VladVocabulary.fit(
        [_unit(np.random.default_rng(5).normal(size=(300, DIM)))],
        n_clusters=8,
        metric="cosine",
        extractor="xfeat",
    )
    with pytest.raises(MapStoreError, match="adapted its vocabulary from"):
        LoopDetector(config, INTRINSICS, None, other, create_scorer("vlad"), MapStore(path))


def test_a_refused_switch_keeps_the_old_vocabulary_and_every_keyframe(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    detector = _detector(20, background=False)
    generic = detector.vocabulary

    def full_disk(*args: object, **kwargs: object) -> None:
        raise MapStoreError("the disk is full: the map keeps its old vocabulary")

    monkeypatch.setattr(detector.store, "replace_vocabulary", full_disk)
    _feed(detector, range(26))
    assert detector.vocabulary_state == "failed"
    assert detector.vocabulary is generic
    _assert_rows_are(detector, generic, 26)
