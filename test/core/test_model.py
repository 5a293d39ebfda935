from pathlib import Path

import numpy as np
import pytest
import torch
from model_fixtures import SMALL, one_seeded_thread  # noqa: F401 - the autouse fixture

from loopgnn_ros.core.model import (
    CheckpointError,
    GnnScorer,
    LoopGNN,
    ModelConfig,
    PairNetVLAD,
    load_checkpoint,
    load_scorer,
    pad_cliques,
    save_checkpoint,
    shipped_checkpoint_path,
)
from loopgnn_ros.core.model.netvlad import NetVLAD
from loopgnn_ros.core.types import Features


def _model() -> LoopGNN:
    """Return a random LoopGNN whose message passing is switched on (gates start at zero)."""
    model = LoopGNN(SMALL).eval()
    for layer in model.gnn.layers:
        torch.nn.init.constant_(layer.gate, 0.7)
    return model


def _descriptors(b: int, n: int, d: int) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.randn(b, n, d), dim=-1)


def _clique(m: int, h: int) -> tuple[torch.Tensor, torch.Tensor]:
    x = torch.randn(m, h)
    s = torch.rand(m, m)
    s = (s + s.T) / 2
    s.fill_diagonal_(1.0)
    return x, s


def test_shapes() -> None:
    model = _model()
    emb = model.embed(_descriptors(3, 50, 16), torch.ones(3, 50, dtype=torch.bool))
    assert emb.shape == (3, 32)
    x, s, mask = pad_cliques([emb[:2], emb], [torch.eye(2), torch.eye(3)])
    assert (
        x.shape == (2, 3, 32) and s.shape == (2, 3, 3) and mask.tolist() == [[True, True, False], [True] * 3]
    )
    logits = model.edge_logits(x, s, mask)
    assert logits.shape == (2, 3, 3)
    scores = model.query_scores(x, s, mask)
    assert scores.shape == (2, 2)
    assert scores[0, 1] == 0.0  # padded candidate
    assert torch.all((scores[1] > 0) & (scores[1] < 1))


def test_padded_keypoints_do_not_change_embedding() -> None:
    model = _model()
    desc = _descriptors(1, 40, 16)
    plain = model.embed(desc, torch.ones(1, 40, dtype=torch.bool))
    padded = torch.cat([desc, 100.0 * torch.randn(1, 25, 16)], dim=1)
    padded[0, -1] = float("nan")
    mask = torch.zeros(1, 65, dtype=torch.bool)
    mask[0, :40] = True
    torch.testing.assert_close(model.embed(padded, mask), plain)


def test_netvlad_is_keypoint_permutation_invariant() -> None:
    layer = NetVLAD(8, 16)
    desc = _descriptors(2, 30, 16)
    mask = torch.ones(2, 30, dtype=torch.bool)
    perm = torch.randperm(30)
    torch.testing.assert_close(layer(desc[:, perm], mask), layer(desc, mask))
    out = layer(desc, mask)
    assert out.shape == (2, 128)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(2))


def test_netvlad_init_from_vocabulary_centres() -> None:
    centres = torch.nn.functional.normalize(torch.randn(8, 16), dim=-1).numpy()
    layer = NetVLAD(8, 16, alpha=50.0)
    layer.init_from_centers(centres)
    # a descriptor equal to a centre is softly assigned to that centre
    weights = torch.softmax(layer.assign(torch.from_numpy(centres)), dim=-1)
    assert torch.all(weights.argmax(-1) == torch.arange(8))
    with pytest.raises(ValueError, match="centres"):
        layer.init_from_centers(np.zeros((4, 16), dtype=np.float32))


def test_query_scores_follow_candidate_permutation() -> None:
    model = _model()
    x, s = _clique(7, 32)
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(6)])
    ones = torch.ones(1, 7, dtype=torch.bool)
    scores = model.query_scores(x[None], s[None], ones)[0]
    permuted = model.query_scores(x[perm][None], s[perm][:, perm][None], ones)[0]
    torch.testing.assert_close(permuted, scores[perm[1:] - 1])


def test_edge_logits_are_symmetric() -> None:
    model = _model()
    x, s = _clique(5, 32)
    logits = model.edge_logits(x[None], s[None], torch.ones(1, 5, dtype=torch.bool))[0]
    torch.testing.assert_close(logits, logits.T)


def test_batched_equals_unbatched() -> None:
    model = _model()
    cliques = [_clique(m, 32) for m in (3, 8, 5)]
    x, s, mask = pad_cliques([c[0] for c in cliques], [c[1] for c in cliques])
    batched = model.query_scores(x, s, mask)
    for i, (xi, si) in enumerate(cliques):
        single = model.query_scores(xi[None], si[None], torch.ones(1, xi.shape[0], dtype=torch.bool))[0]
        torch.testing.assert_close(batched[i, : xi.shape[0] - 1], single)


def test_pair_netvlad_has_no_message_passing() -> None:
    model = PairNetVLAD(SMALL).eval()
    assert model.config.depth == 0 and model.config.name == "pair-netvlad"
    assert len(model.gnn.layers) == 0
    # without message passing an edge's score does not depend on the other clique members
    x, s = _clique(5, 32)
    full = model.query_scores(x[None], s[None], torch.ones(1, 5, dtype=torch.bool))[0]
    pair = model.query_scores(x[[0, 2]][None], s[[0, 2]][:, [0, 2]][None], torch.ones(1, 2, dtype=torch.bool))
    torch.testing.assert_close(pair[0, 0], full[1])


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    model = _model()
    path = tmp_path / "model.pt"
    save_checkpoint(path, model, extractor="xfeat", vocabulary="vlad_xfeat.npz", meta={"epochs": 3})
    loaded, info = load_checkpoint(path)
    assert info.model == SMALL and info.extractor == "xfeat" and info.meta == {"epochs": 3}
    assert info.vocabulary == "vlad_xfeat.npz" and info.name == "loopgnn"
    desc = _descriptors(2, 20, 16)
    mask = torch.ones(2, 20, dtype=torch.bool)
    torch.testing.assert_close(loaded.embed(desc, mask), model.embed(desc, mask), rtol=0, atol=0)
    x, s = _clique(4, 32)
    ones = torch.ones(1, 4, dtype=torch.bool)
    torch.testing.assert_close(
        loaded.query_scores(x[None], s[None], ones),
        model.query_scores(x[None], s[None], ones),
        rtol=0,
        atol=0,
    )
    half = tmp_path / "half.pt"
    save_checkpoint(half, model, half=True)
    small, _ = load_checkpoint(half)
    assert half.stat().st_size < 0.6 * path.stat().st_size
    torch.testing.assert_close(small.embed(desc, mask), model.embed(desc, mask), rtol=0.05, atol=0.02)


def test_checkpoint_rejects_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "model.pt"
    save_checkpoint(path, LoopGNN(SMALL))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated or foreign"):
        load_checkpoint(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a loopgnn_ros checkpoint"):
        load_checkpoint(foreign)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError):
        load_checkpoint(text)
    with pytest.raises(FileNotFoundError, match="loopgnn train"):
        load_checkpoint(tmp_path / "missing.pt")


def test_scorer_protocol(tmp_path: Path) -> None:
    path = tmp_path / "model.pt"
    save_checkpoint(path, LoopGNN(SMALL))
    scorer = load_scorer(path)
    assert isinstance(scorer, GnnScorer) and scorer.name == "loopgnn" and scorer.needs_embedding
    rng = np.random.default_rng(0)
    feats = []
    for n in (30, 0, 12):
        desc = rng.normal(size=(n, 16)).astype(np.float32)
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-9)
        feats.append(Features(np.zeros((n, 2), np.float32), desc, np.ones(n, np.float32), (64, 64)))
    emb = np.stack([scorer.embed(f) for f in feats])
    assert emb.shape == (3, 32) and emb.dtype == np.float32
    np.testing.assert_allclose(scorer.embed_descriptors([f.descriptors for f in feats]), emb, atol=1e-5)
    sim = np.eye(3, dtype=np.float32)
    scores = scorer.score(emb, sim)
    assert scores.shape == (2,) and np.all((scores >= 0) & (scores <= 1))
    assert scorer.score(emb[:1], sim[:1, :1]).shape == (0,)
    with pytest.raises(ValueError, match="embeddings"):
        scorer.score(None, sim)
    bad = Features(
        np.zeros((4, 2), np.float32), np.zeros((4, 32), np.float32), np.ones(4, np.float32), (8, 8)
    )
    with pytest.raises(ValueError, match="extractor"):
        scorer.embed(bad)


def test_scorer_unpacks_orb_bits(tmp_path: Path) -> None:
    path = tmp_path / "orb.pt"
    save_checkpoint(path, LoopGNN(ModelConfig(descriptor_dim=256, n_clusters=8, node_dim=32, depth=1)))
    scorer = load_scorer(path)
    packed = np.random.default_rng(0).integers(0, 256, size=(20, 32), dtype=np.uint8)
    bits = np.unpackbits(packed, axis=1).astype(np.float32)
    np.testing.assert_allclose(
        scorer.embed_descriptors([packed]), scorer.embed_descriptors([bits]), atol=1e-6
    )
    save_checkpoint(tmp_path / "float16.pt", LoopGNN(SMALL))  # 32 bytes = 256 bits do not fit 16-D
    with pytest.raises(ValueError, match="16-D descriptors"):
        load_scorer(tmp_path / "float16.pt").embed_descriptors([packed])


def test_shipped_checkpoint_path() -> None:
    assert shipped_checkpoint_path("loopgnn").name == "loopgnn.pt"
    assert shipped_checkpoint_path("pair-netvlad").parent.name == "weights"
    with pytest.raises(ValueError, match="unknown checkpoint"):
        shipped_checkpoint_path("calc")


def test_shipped_nclt_checkpoint_loads_as_a_fine_tuned_loopgnn() -> None:
    scorer = load_scorer(shipped_checkpoint_path("loopgnn_nclt"))
    shipped = load_scorer(shipped_checkpoint_path("loopgnn"))
    assert scorer.info.extractor == shipped.info.extractor == "xfeat"
    assert scorer.model.config == shipped.model.config  # fine-tuned: the same architecture, other weights
    first = next(iter(scorer.model.state_dict()))
    assert not torch.equal(scorer.model.state_dict()[first], shipped.model.state_dict()[first])


def test_message_passing_uses_the_clique() -> None:
    model = _model()
    x, s = _clique(5, 32)
    ones = torch.ones(1, 5, dtype=torch.bool)
    full = model.query_scores(x[None], s[None], ones)[0]
    x2 = x.clone()
    x2[4] = torch.randn(32)  # change a third node: the (0, 1) score moves only through message passing
    other = model.query_scores(x2[None], s[None], ones)[0]
    assert not torch.allclose(full[0], other[0])
    fresh = LoopGNN(SMALL).eval()  # gates at zero: a fresh stack is the identity
    torch.testing.assert_close(fresh.gnn(x[None], fresh.edge_embedding(s[None]), ones), x[None])


def test_appearance_free_model_scores_the_similarity_structure_only(tmp_path: Path) -> None:
    config = ModelConfig(**{**SMALL.to_dict(), "appearance": False})
    model = LoopGNN(config).eval()
    for layer in model.gnn.layers:
        torch.nn.init.constant_(layer.gate, 0.7)
    x, s = _clique(6, 32)
    ones = torch.ones(1, 6, dtype=torch.bool)
    scores = model.query_scores(x[None], s[None], ones)
    # node features are ignored ...
    torch.testing.assert_close(model.query_scores(torch.randn(1, 6, 32), s[None], ones), scores)
    # ... but the other clique members' similarities are not (consensus)
    s2 = s.clone()
    s2[3:, 3:] = torch.rand(3, 3)
    s2 = (s2 + s2.T) / 2
    s2.fill_diagonal_(1.0)
    assert not torch.allclose(model.query_scores(x[None], s2[None], ones)[0, 0], scores[0, 0])
    path = tmp_path / "blank.pt"
    save_checkpoint(path, model, half=True)
    _, info = load_checkpoint(path)
    assert info.model.appearance is False


def _reference_gat_layer(
    layer: torch.nn.Module, x: torch.Tensor, edges: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """The layer written out node by node: a_ij = softmax_j LeakyReLU(a_dst.h_i + a_src.h_j + w.e_ij)."""
    b, m, dim = x.shape
    heads = layer.heads
    out = torch.empty_like(x)
    u = layer.edge_value.weight.view(heads, -1, edges.shape[-1])
    for bi in range(b):
        h = layer.proj(layer.norm(x[bi])).view(m, heads, -1)
        for i in range(m):
            message = torch.zeros(heads, dim // heads)
            for k in range(heads):
                logit = (h[i, k] * layer.att_dst[k]).sum() + (h[:, k] * layer.att_src[k]).sum(-1)
                logit = torch.nn.functional.leaky_relu(logit + edges[bi, i] @ layer.att_edge.weight[k], 0.2)
                a = torch.softmax(logit.masked_fill(~mask[bi], float("-inf")), dim=0)
                message[k] = a @ h[:, k] + u[k] @ (a @ edges[bi, i])
            out[bi, i] = x[bi, i] + layer.gate * torch.nn.functional.elu(message.reshape(-1))
    return out


def test_gat_layer_matches_the_per_node_formula() -> None:
    from loopgnn_ros.core.model.gat import GATLayer

    torch.manual_seed(3)
    layer = GATLayer(dim=32, edge_dim=8, heads=4, dropout=0.0).eval()
    with torch.no_grad():
        layer.gate.fill_(0.7)
        x = torch.randn(2, 9, 32)
        edges = torch.rand(2, 9, 9, 8)
        mask = torch.ones(2, 9, dtype=torch.bool)
        mask[1, 6:] = False  # a padded clique takes the masked path
        fast = layer(x, edges, mask)
        ref = _reference_gat_layer(layer, x, edges, mask)
    assert torch.allclose(fast, ref, atol=1e-5)
