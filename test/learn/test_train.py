import shlex

import numpy as np
import pytest
import torch

from loopgnn_ros.core.clique import build_clique, cosine_similarity
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.model import LoopGNN, ModelConfig
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.learn.dataset import DescriptorCache, build_pools
from loopgnn_ros.learn.train import TrainConfig, clique_loss, evaluate_pools, pool_query_scores, train_model

POOL_RETRIEVAL = RetrievalConfig(min_neighbours=5, exclude_recent=2)
SMALL = ModelConfig(
    descriptor_dim=16, n_clusters=8, node_dim=32, edge_dim=8, depth=2, heads=4, head_hidden=16
)
N_DESC = 30


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float32)


class ToyWorld:
    """Places with prototype descriptor sets; place 4 is an alias sharing most descriptors with place 0."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.prototypes = [_unit(self.rng.normal(size=(N_DESC, 16))) for _ in range(4)]
        alias = self.prototypes[0].copy()
        alias[: N_DESC // 2] = _unit(self.rng.normal(size=(N_DESC // 2, 16)))
        self.prototypes.append(alias)
        self.positions = [20.0 * p for p in range(4)] + [500.0]

    def view(self, place: int) -> tuple[np.ndarray, np.ndarray]:
        desc = _unit(self.prototypes[place] + 0.15 * self.rng.normal(size=(N_DESC, 16)))
        pose = np.eye(4)
        pose[0, 3] = self.positions[place] + self.rng.uniform(-1, 1)
        return desc, pose

    def sequence(self, name: str, passes: int) -> DescriptorCache:
        places = [p for _ in range(passes) for p in range(5)]
        views = [self.view(p) for p in places]
        return DescriptorCache(
            name=name,
            world="toy",
            extractor="toy",
            descriptors=np.stack([v[0] for v in views]).astype(np.float16),
            counts=np.full(len(views), N_DESC, dtype=np.int64),
            stamps_ns=np.arange(len(views), dtype=np.int64),
            gt_poses=np.stack([v[1] for v in views]),
        )

    def vocabulary(self) -> VladVocabulary:
        return VladVocabulary(_unit(self.rng.normal(size=(8, 16))), "cosine", "toy")


def test_clique_loss_known_values() -> None:
    logits = torch.zeros(1, 3, 3)
    labels = torch.zeros(1, 3, 3, dtype=torch.bool)
    mask = torch.tensor([[True, True, False]])
    # one valid edge (0, 1), BCE(0, 0) = log 2, counted once in all edges and once as a query edge
    loss = clique_loss(logits, labels, mask, query_weight=2.0)
    assert float(loss) == pytest.approx(3 * np.log(2), rel=1e-6)


def test_pools_hold_intra_and_inter_sequence_cliques() -> None:
    world = ToyWorld()
    vocab = world.vocabulary()
    caches = [world.sequence("a", 3), world.sequence("b", 3)]
    (pool,) = build_pools(caches, vocab, retrieval=POOL_RETRIEVAL)
    assert pool.offsets.tolist() == [0, 15, 30] and len(pool.cliques) == 30
    inter = [c for c in pool.cliques if any((c.query < 15) != (n < 15) for n in c.candidates)]
    assert inter
    cache, i = pool.locate(17)
    assert cache.name == "b" and i == 2
    # labels: same place is a loop, the alias place is not
    assert pool.labels[0, 5] and not pool.labels[0, 4] and pool.labels[4, 19]
    separate = build_pools(caches, vocab, retrieval=POOL_RETRIEVAL, inter_sequence=False)
    assert len(separate) == 2


@pytest.mark.slow
def test_alias_scores_lower_after_training() -> None:
    world = ToyWorld()
    vocab = world.vocabulary()
    train = build_pools([world.sequence("a", 4), world.sequence("b", 4)], vocab, retrieval=POOL_RETRIEVAL)
    val = build_pools([world.sequence("v", 3)], vocab, retrieval=POOL_RETRIEVAL, inter_sequence=False)
    torch.manual_seed(0)
    model = LoopGNN(SMALL)
    model.encoder.netvlad.init_from_centers(vocab.centers)

    # held-out clique: query and three revisits of place 0, one alias view, one other place
    views = [world.view(p) for p in (0, 0, 0, 0, 4, 2)]
    desc = torch.from_numpy(np.stack([v[0] for v in views]))
    vlad = vocab.encode_batch([v[0] for v in views])
    clique = build_clique(0, [1, 2, 3, 4, 5], cosine_similarity(vlad))
    assert clique.similarity[0, 4] > clique.similarity[0, 5]  # the alias looks like the query

    def scores() -> np.ndarray:
        model.eval()
        with torch.no_grad():
            x = model.embed(desc, torch.ones(desc.shape[:2], dtype=torch.bool))
            sim = torch.from_numpy(clique.similarity)[None]
            return model.query_scores(x[None], sim, torch.ones(1, 6, dtype=torch.bool))[0].numpy()

    before = scores()
    result = train_model(
        model, train, val, TrainConfig(epochs=15, lr=3e-3, seed=0, patience=20), progress=False
    )
    after = scores()
    assert after[3] < before[3]
    assert after[3] < after[:3].min()
    assert len(result.history) == 15 and result.best_ap > 0.5
    ap, mr = evaluate_pools(model, val)
    assert ap == pytest.approx(result.best_ap) and mr == pytest.approx(result.best_mr)


def test_training_is_reproducible() -> None:
    def run() -> np.ndarray:
        world = ToyWorld(seed=1)
        vocab = world.vocabulary()
        pools = build_pools([world.sequence("a", 2)], vocab, retrieval=POOL_RETRIEVAL)
        torch.manual_seed(0)
        model = LoopGNN(SMALL)
        train_model(model, pools, [], TrainConfig(epochs=1, lr=1e-3, seed=3), progress=False)
        return pool_query_scores(model, pools[0])[1]

    np.testing.assert_array_equal(run(), run())


def test_descriptor_cache_round_trip(tmp_path) -> None:
    cache = ToyWorld().sequence("a", 1)
    path = tmp_path / "a.npz"
    cache.save(path)
    loaded = DescriptorCache.load(path)
    assert loaded.name == "a" and loaded.world == "toy" and len(loaded) == 5
    np.testing.assert_array_equal(loaded.descriptor_set(3), cache.descriptor_set(3))
    assert loaded.gt_poses is not None
    np.testing.assert_array_equal(loaded.labels(), cache.labels())
    truncated = tmp_path / "bad.npz"
    truncated.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="re-extract"):
        DescriptorCache.load(truncated)


def test_frozen_netvlad_stays_at_initialisation() -> None:
    world = ToyWorld(seed=2)
    vocab = world.vocabulary()
    pools = build_pools([world.sequence("a", 2)], vocab, retrieval=POOL_RETRIEVAL)
    torch.manual_seed(0)
    model = LoopGNN(SMALL)
    model.encoder.netvlad.init_from_centers(vocab.centers)
    before = {k: v.clone() for k, v in model.encoder.netvlad.state_dict().items()}
    head_before = model.head.mlp[0].weight.clone()
    train_model(model, pools, pools, TrainConfig(epochs=1, lr=1e-2, freeze_netvlad=True), progress=False)
    for key, value in model.encoder.netvlad.state_dict().items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0)
    assert not torch.equal(model.head.mlp[0].weight, head_before)


@pytest.mark.slow
def test_train_command_writes_a_loadable_checkpoint(tmp_path) -> None:
    import argparse

    from loopgnn_ros.cli import main as cli_main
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
    argv += " --epochs 1 --depth 1"
    argv += f" --freeze-netvlad --vocabulary {vocab_path} --cache-dir {cache_dir} --out {out}"
    args = parser.parse_args(argv.split())
    assert command.run(args) == 0
    scorer = load_scorer(out)
    assert scorer.name == "loopgnn" and scorer.info.vocabulary == "vocab.npz"
    assert scorer.backend == "onnxruntime" and out.with_suffix(".onnx").is_file()  # exported beside it
    assert scorer.info.meta["train_sequences"] == ["toy-train"] and len(scorer.info.meta["history"]) == 1
    assert scorer.embed_descriptors([world.view(0)[0]]).shape == (1, 256)
    # fine-tuning keeps the checkpoint's architecture (depth 1), ignores --depth, and records its origin
    tuned = tmp_path / "tuned.pt"
    argv2 = argv.replace(f"--out {out}", f"--out {tuned}").replace("--depth 1", "--depth 4")
    assert cli_main(["train", *argv2.split(), "--init", str(out), "--no-progress"]) == 0
    tuned_scorer = load_scorer(tuned)
    assert tuned_scorer.info.model.depth == 1 and tuned_scorer.info.meta["init_from"] == str(out)
    # through the command line the checkpoint records the command that trained it
    command_line = ["loopgnn", "train", *argv2.split(), "--init", str(out), "--no-progress"]
    assert tuned_scorer.info.meta["command"] == shlex.join(command_line)
    assert "command" not in scorer.info.meta  # run() called directly: no command line to record
    start = load_scorer(out).model.state_dict()
    assert any(not torch.equal(v, start[k]) for k, v in tuned_scorer.model.state_dict().items())
    # a missing checkpoint is a clear error, not a traceback
    assert command.run(parser.parse_args([*argv2.split(), "--init", str(tmp_path / "nope.pt")])) == 2


def test_orb_caches_give_packed_bytes_that_the_network_unpacks() -> None:
    from loopgnn_ros.learn.train import _descriptor_tensors

    packed = np.random.default_rng(0).integers(0, 256, size=(2, 10, 32), dtype=np.uint8)
    cache = DescriptorCache(
        name="orb",
        world="w",
        extractor="orb",
        descriptors=packed.astype(np.float16),  # caches keep descriptors as float16; bytes are exact
        counts=np.array([10, 7], dtype=np.int64),
        stamps_ns=np.arange(2, dtype=np.int64),
    )
    rows = cache.descriptor_set(1)
    assert rows.dtype == np.uint8
    np.testing.assert_array_equal(rows, packed[1, :7])
    desc, mask = _descriptor_tensors([cache.descriptor_set(0), rows], 256, 0, None)
    assert desc.shape == (2, 10, 256) and mask.sum().item() == 17
    np.testing.assert_array_equal(desc[1, :7].numpy(), np.unpackbits(packed[1, :7], axis=1))
