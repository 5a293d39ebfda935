"""The detector's PCA + faiss retrieval: the index rebuilt from a map file equals the live one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from detector_world import INTRINSICS, World, circle_poses, keyframes

from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.projection import VladProjection
from loopgnn_ros.core.scoring import VladScorer
from loopgnn_ros.core.store import MapStore
from loopgnn_ros.core.vlad import VladVocabulary


@pytest.fixture(scope="module")
def observed() -> tuple[list, list, VladVocabulary]:
    rng = np.random.default_rng(2)
    poses = circle_poses(laps=1.2, step_m=1.0)
    feats = [World.ring(n_points=3000).observe(p, rng) for p in poses]
    vocabulary = VladVocabulary.fit(
        [f.descriptors for f in feats[::3]], n_clusters=8, metric="cosine", extractor="xfeat"
    )
    vlads = vocabulary.encode_batch([f.descriptors for f in feats])
    return poses, feats, vocabulary.with_projection(VladProjection.fit(vlads, 24, whiten=True))


@pytest.mark.parametrize("search", ["flat", "sq16", "sq8"])  # deterministic kinds (not a threaded HNSW)
def test_index_rebuilt_from_the_map_equals_the_live_one(
    observed: tuple[list, list, VladVocabulary], tmp_path: Path, search: str
) -> None:
    poses, feats, vocabulary = observed
    retrieval = RetrievalConfig(exclude_recent=5, search=search, raw_dtype="float16")
    config = DetectorConfig(scorer="vlad", accept_unverified=True, retrieval=retrieval)
    live = LoopDetector(config, INTRINSICS, None, vocabulary, VladScorer(), MapStore(tmp_path / "m.db"))
    results = [live.process_features(kf, f) for kf, f in zip(keyframes(poses), feats, strict=True)]
    assert any(r.candidates for r in results)
    live.store.close()
    reloaded = LoopDetector(config, INTRINSICS, None, vocabulary, VladScorer(), MapStore(tmp_path / "m.db"))
    assert len(reloaded) == len(live) == len(poses)
    np.testing.assert_array_equal(reloaded.index.ids, live.index.ids)
    for f in feats[::4]:
        vlad = vocabulary.encode(f.descriptors)
        (ids_a, sims_a), (ids_b, sims_b) = live.index.query(vlad), reloaded.index.query(vlad)
        np.testing.assert_array_equal(ids_b, ids_a)
        np.testing.assert_allclose(sims_b, sims_a, atol=1e-5)  # batched vs row-wise projection rounding
        np.testing.assert_array_equal(reloaded.index.descriptors(ids_a), live.index.descriptors(ids_a))
    reloaded.store.close()
