"""Tests of the clique scorers and the scorer factory (with a real, small LoopGNN checkpoint)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from detector_world import INTRINSICS, World, circle_poses, keyframes

from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
from loopgnn_ros.core.model.checkpoint import save_checkpoint
from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig
from loopgnn_ros.core.scoring import CliqueScorer, VerifyAllScorer, VladScorer, create_scorer
from loopgnn_ros.core.types import Features
from loopgnn_ros.core.vlad import VladVocabulary

SIMILARITY = np.array(
    [[1.0, 0.9, -0.2, 0.4], [0.9, 1.0, 0.1, 0.3], [-0.2, 0.1, 1.0, 0.0], [0.4, 0.3, 0.0, 1.0]], np.float32
)


def test_vlad_scorer_uses_query_row() -> None:
    scorer = VladScorer()
    assert isinstance(scorer, CliqueScorer) and not scorer.needs_embedding
    np.testing.assert_allclose(scorer.score(None, SIMILARITY), [0.9, 0.0, 0.4])
    with pytest.raises(ValueError, match="square"):
        scorer.score(None, SIMILARITY[:2])


def test_verify_all_scores_one() -> None:
    scorer = VerifyAllScorer()
    np.testing.assert_array_equal(scorer.score(None, SIMILARITY), [1.0, 1.0, 1.0])
    assert scorer.score(None, SIMILARITY[:1, :1]).shape == (0,)
    assert scorer.name == "xfeat-ransac"


def test_factory_names_and_fallback(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    assert create_scorer("vlad").name == "vlad"
    assert create_scorer("xfeat-ransac").name == "xfeat-ransac"
    with pytest.raises(ValueError, match="unknown scorer"):
        create_scorer("dbow")
    with caplog.at_level(logging.WARNING, logger="loopgnn_ros.core.scoring"):
        fallback = create_scorer("loopgnn", tmp_path / "missing.pt")
    assert isinstance(fallback, VerifyAllScorer)
    assert "falling back to xfeat-ransac" in caplog.text and "missing.pt" in caplog.text


SMALL = ModelConfig(
    descriptor_dim=64, n_clusters=8, node_dim=32, edge_dim=8, depth=2, heads=4, head_hidden=16
)


def test_checkpoint_scorer_in_the_detector(tmp_path: Path) -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    path = tmp_path / "loopgnn.pt"
    save_checkpoint(path, LoopGNN(SMALL).eval(), extractor="xfeat")
    scorer = create_scorer("loopgnn", path)
    assert scorer.name == "loopgnn" and scorer.needs_embedding
    rng = np.random.default_rng(0)
    world = World.ring(n_points=3000)
    poses = circle_poses(laps=0.5, step_m=1.0)
    feats: list[Features] = [world.observe(p, rng) for p in poses]
    emb = scorer.embed(feats[0])
    assert emb is not None and emb.shape == (32,)
    vocab = VladVocabulary.fit(
        [f.descriptors for f in feats[::3]], n_clusters=8, metric="cosine", extractor="xfeat"
    )
    config = DetectorConfig(scorer="loopgnn", score_threshold=0.0, max_verifications=1)
    detector = LoopDetector(config, INTRINSICS, None, vocab, scorer)
    results = [detector.process_features(kf, f) for kf, f in zip(keyframes(poses), feats, strict=True)]
    scored = [c for r in results for c in r.candidates]
    assert scored and all(0.0 <= c.score <= 1.0 for c in scored)
    assert all(sum(c.verified for c in r.candidates) <= 1 for r in results)
    assert [e[0] for e in detector.store.embeddings()] == list(range(len(poses)))
    assert any(r.timings_ms["embed"] > 0.0 for r in results)
