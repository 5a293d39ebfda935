"""Training on a tiny heavy-replica world (real rendering and extraction) lowers the clique loss."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from loopgnn_ros.core.features import create_extractor
from loopgnn_ros.core.image import prepare_image
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.model import LoopGNN, ModelConfig
from loopgnn_ros.core.vlad import VladVocabulary, shipped_vocabulary_path
from loopgnn_ros.data.synth.generator import make_sequence
from loopgnn_ros.learn.dataset import build_pools, extract_cache
from loopgnn_ros.learn.train import TrainConfig, evaluate_pools, train_model

FRAMES = 150  # at 1 Hz: 550 m, 3.4 laps of the 160 m figure-8, every frame a keyframe 4 m apart


@pytest.mark.slow
def test_training_on_a_tiny_replica_world_lowers_the_loss() -> None:
    torch.set_num_threads(1)
    world = make_sequence("td2", seed=0, n_frames=FRAMES, split="train", aliasing="heavy")
    assert len(world.replicas) >= 4  # the world holds exact copies of motifs and objects
    raw = world.dataset  # rendered at a quarter of TD2's 1024 x 544 pixels, to keep the test short
    small_raw = replace(
        raw,
        frame_rate_hz=1.0,
        width=raw.width // 2,
        height=raw.height // 2,
        valid_rows=raw.valid_rows // 2,
        intrinsics=raw.intrinsics.scaled(raw.width // 2, raw.height // 2),
    )
    seq = replace(world, dataset=small_raw)
    config = seq.dataset

    def keyframes():  # (stamp, prepared image, gt pose) per frame
        for i in range(FRAMES):
            frame = seq.frame(i)
            assert frame.image.shape[:2] == (config.height, config.width)
            image = prepare_image(frame.image, 256, 256, round(config.valid_rows * 256 / config.height))
            yield frame.stamp_ns, image, frame.gt_pose

    extractor = create_extractor("xfeat", max_keypoints=256)
    cache = extract_cache(seq.name, seq.name, keyframes(), extractor, total=FRAMES)
    vocabulary = VladVocabulary.load(shipped_vocabulary_path("xfeat"))
    (pool,) = build_pools([cache], vocabulary, retrieval=RetrievalConfig(min_neighbours=10, exclude_recent=5))
    positives = int(pool.labels.sum())
    assert positives > 0 and len(pool.cliques) > 50

    torch.manual_seed(0)
    small = ModelConfig(node_dim=64, depth=2, heads=2, head_hidden=32, appearance=False)
    model = LoopGNN(small)
    model.encoder.netvlad.init_from_centers(vocabulary.centers)
    model.eval()
    ap_before, _ = evaluate_pools(model, [pool])
    train = TrainConfig(epochs=4, lr=3e-3, seed=0, patience=10, freeze_netvlad=True, train_keypoints=256)
    result = train_model(model, [pool], [], train, progress=False)
    losses = [h["loss"] for h in result.history]
    assert len(losses) == 4 and losses[-1] < losses[0], losses
    ap_after, _ = evaluate_pools(model, [pool])
    assert ap_after > ap_before, (ap_before, ap_after)
    assert np.isfinite(losses).all()
