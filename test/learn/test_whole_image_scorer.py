"""The detector node's calc and loopcnn scorers: shipped checkpoints, scored as the evaluation rows are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.scoring import ImageScorer, VerifyAllScorer, create_scorer
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.learn.whole_image import load_describer, shipped_whole_image_path, whole_image_similarity

INTRINSICS = CameraIntrinsics(fx=100.0, fy=100.0, cx=80.0, cy=60.0, width=160, height=120)


def _images(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    places = [rng.integers(0, 256, (12, 16, 3)).repeat(10, 0).repeat(10, 1) for _ in range(3)]
    return [
        np.clip(places[i % 3] + rng.integers(-20, 21, (120, 160, 3)), 0, 255).astype(np.uint8)
        for i in range(n)
    ]


def _features(i: int) -> Features:
    rng = np.random.default_rng(i)
    desc = rng.normal(size=(64, 32)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return Features(
        rng.uniform(0, 100, (64, 2)).astype(np.float32), desc, np.ones(64, np.float32), (160, 120)
    )


@pytest.mark.parametrize("model", ["calc", "loopcnn"])
def test_node_scorer_scores_like_the_evaluation_row(model: str) -> None:
    scorer = create_scorer(model)
    assert isinstance(scorer, ImageScorer) and scorer.name == model
    vocabulary = VladVocabulary.fit(
        [_features(i).descriptors for i in range(8)], n_clusters=4, metric="cosine", extractor="xfeat"
    )
    config = DetectorConfig(scorer=model, accept_unverified=True, retrieval=RetrievalConfig(exclude_recent=0))
    detector = LoopDetector(config, INTRINSICS, None, vocabulary, scorer)
    images = _images(9)
    results = [
        detector.process_features(Keyframe(i, i + 1, np.eye(4)), _features(i), images[i]) for i in range(9)
    ]
    # the evaluation row's descriptors (the same network on the same prepared images) and score
    describer = load_describer(shipped_whole_image_path(model))
    from loopgnn_ros.learn.image_sets import resize_for_network

    descriptors = describer.describe(np.stack([resize_for_network(im) for im in images]))
    stored = dict(detector.store.embeddings())
    assert sorted(stored) == list(range(9))
    np.testing.assert_allclose(np.vstack([stored[i] for i in range(9)]), descriptors, atol=1e-5)
    last = results[-1]
    assert len(last.candidates) == 8
    for cand in last.candidates:
        expected = whole_image_similarity(descriptors[8:9], descriptors[cand.match_id : cand.match_id + 1])
        assert cand.score == pytest.approx(float(expected[0, 0]), abs=1e-5)
    # the revisits of place 8 % 3 = 2 score highest
    best = max(last.candidates, key=lambda c: c.score)
    assert best.match_id % 3 == 2
    with pytest.raises(ValueError, match="whole images"):
        detector.process_features(Keyframe(9, 10, np.eye(4)), _features(9))


def test_wrong_or_missing_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="is a loopcnn checkpoint, not calc"):
        create_scorer("calc", shipped_whole_image_path("loopcnn"))
    assert isinstance(create_scorer("loopcnn", tmp_path / "none.pt"), VerifyAllScorer)  # a warned fallback


def test_the_shipped_nclt_calc_loads_as_a_node_scorer() -> None:
    path = shipped_whole_image_path("calc").with_name("calc_nclt.pt")
    scorer = create_scorer("calc", path)
    assert isinstance(scorer, ImageScorer) and scorer.name == "calc"
    assert load_describer(path).meta.get("train_images") == 1477  # the 4 NCLT train worlds
