"""``--per-sequence-vocabulary``: each pool's cliques come from a vocabulary fitted on its own keyframes."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_train import POOL_RETRIEVAL, SMALL, ToyWorld

from loopgnn_ros.core.model import LoopGNN
from loopgnn_ros.learn.dataset import build_pools
from loopgnn_ros.learn.train import TrainConfig, train_model
from loopgnn_ros.learn.vocabulary import OwnVocabularies, VocabularyFit, fit_vlad, vocabulary_key

FIT = VocabularyFit(clusters=8, pca_dim=4)


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _sequences(passes: int = 3) -> list:
    a, b = ToyWorld(seed=0).sequence("a", passes), ToyWorld(seed=1).sequence("b", passes)
    b.world = "other"
    return [a, b]


def test_each_pool_gets_its_own_vocabulary_and_other_edge_inputs(tmp_path) -> None:
    caches = _sequences()
    base = ToyWorld(seed=5).vocabulary()
    shipped = build_pools(caches, base, retrieval=POOL_RETRIEVAL)
    own = OwnVocabularies(base, FIT, cache_dir=tmp_path)
    pools = build_pools(caches, base, retrieval=POOL_RETRIEVAL, vocabulary_of=own)
    assert sorted(own.chosen) == ["a", "b"] and all(v.startswith("own:") for v in own.chosen.values())
    assert len({p.vocabulary_key for p in pools}) == 2 and vocabulary_key(base) not in {
        p.vocabulary_key for p in pools
    }
    # fit-vocab's procedure on every second keyframe of the sequence, nothing else
    a = caches[0]
    direct = fit_vlad(
        [a.descriptor_set(i) for i in range(0, len(a), 2)], metric="cosine", extractor="toy", fit=FIT
    )
    mine = own.own([a])
    np.testing.assert_array_equal(mine.centers, direct.centers)
    assert mine.projection is not None and mine.projection.dim == 4
    # the edge inputs differ from the shipped vocabulary's
    for p_own, p_base in zip(pools, shipped, strict=True):
        assert p_own.caches[0].name == p_base.caches[0].name
        assert any(
            c.nodes.shape != d.nodes.shape or not np.allclose(c.similarity, d.similarity)
            for c, d in zip(p_own.cliques, p_base.cliques, strict=True)
        )
    # the VLAD rows kept on a sequence follow the vocabulary: back to the shipped one, its rows again
    again = build_pools(caches, base, retrieval=POOL_RETRIEVAL)
    np.testing.assert_array_equal(again[0].cliques[3].similarity, shipped[0].cliques[3].similarity)
    # fitted vocabularies are cached under a key of the descriptors and the fit
    files = sorted(tmp_path.glob("vocab-*.npz"))
    assert len(files) == 2
    cached = OwnVocabularies(base, FIT, cache_dir=tmp_path).own([a])
    np.testing.assert_array_equal(cached.centers, mine.centers)
    OwnVocabularies(base, replace(FIT, seed=1), cache_dir=tmp_path).own([a])
    assert len(sorted(tmp_path.glob("vocab-*.npz"))) == 3


def test_probability_draws_own_or_base_per_pool() -> None:
    caches = _sequences()
    base = ToyWorld(seed=5).vocabulary()
    none = OwnVocabularies(base, FIT, probability=0.0)
    pools = build_pools(caches, base, retrieval=POOL_RETRIEVAL, vocabulary_of=none)
    assert all(p.vocabulary_key == vocabulary_key(base) for p in pools)
    assert all(v.startswith("base:") for v in none.chosen.values())
    with pytest.raises(ValueError, match="probability"):
        OwnVocabularies(base, probability=1.5)


def test_training_on_own_vocabularies_lowers_the_loss() -> None:
    world = ToyWorld(seed=2)
    base = world.vocabulary()
    own = OwnVocabularies(base, FIT)
    pools = build_pools([world.sequence("a", 4)], base, retrieval=POOL_RETRIEVAL, vocabulary_of=own)
    torch.manual_seed(0)
    model = LoopGNN(replace(SMALL, appearance=False))
    config = TrainConfig(epochs=6, lr=3e-3, seed=0, patience=10, freeze_netvlad=True)
    result = train_model(model, pools, [], config, progress=False)
    losses = [h["loss"] for h in result.history]
    assert losses[-1] < losses[0]


def test_train_command_records_the_vocabularies(tmp_path) -> None:
    from loopgnn_ros.commands import train as command
    from loopgnn_ros.core.model import load_scorer

    world = ToyWorld(seed=3)
    vocab_path = tmp_path / "vocab.npz"
    world.vocabulary().save(vocab_path)
    cache_dir = tmp_path / "cache"
    for split, seed in (("train", 0), ("val", 5)):
        world.sequence(f"toy-{split}", 2).save(cache_dir / f"synth-td2-{split}-{seed}-40-xfeat.npz")
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    out = tmp_path / "model.pt"
    argv = "--synthetic td2 --aliasing none --train-seeds 0 --val-seeds 5 --frames 40 --exclude-recent 2"
    argv += f" --epochs 1 --depth 1 --no-appearance --freeze-netvlad --vocabulary {vocab_path}"
    argv += f" --cache-dir {cache_dir} --out {out} --no-progress --per-sequence-vocabulary"
    assert command.run(parser.parse_args(argv.split())) == 0
    meta = load_scorer(out).info.meta
    record = meta["per_sequence_vocabulary"]
    assert meta["train_config"]["per_sequence_vocabulary"] is True
    assert list(record["pools"]) == ["toy-train"] and list(record["val_pools"]) == ["toy-val"]
    assert record["fit"]["stride"] == 2 and record["fit"]["clusters"] == 64
    assert len(list(cache_dir.glob("vocab-toy-*.npz"))) == 2
    mixed = parser.parse_args([*argv.split(), "--own-vocabulary-probability", "0.5"])
    assert command.run(mixed) == 0
    assert load_scorer(out).info.meta["per_sequence_vocabulary"]["val_with_base_too"] is True
    assert command.run(parser.parse_args([*argv.split(), "--own-vocabulary-probability", "2"])) == 2
