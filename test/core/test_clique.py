import numpy as np

from loopgnn_ros.core.clique import (
    build_clique,
    cosine_similarity,
    retrieval_cliques,
    top_k,
)
from loopgnn_ros.core.index import RetrievalConfig


def test_neighbour_count_clips_to_eligible() -> None:
    cfg = RetrievalConfig(retrieval_ratio=0.01, min_neighbours=5)
    assert cfg.neighbour_count(10_000, 10_000) == 100
    assert cfg.neighbour_count(100_000, 100_000) == 100
    assert cfg.neighbour_count(300, 300) == 5
    assert cfg.neighbour_count(3, 3) == 3
    assert RetrievalConfig(min_neighbours=5, max_neighbours=10).neighbour_count(2000, 2000) == 10
    assert cfg.neighbour_count(0, 0) == 0


def test_cosine_similarity_known_values() -> None:
    a = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0], [0.0, 0.0]])
    sim = cosine_similarity(a)
    np.testing.assert_allclose(sim[0], [1.0, 0.0, np.sqrt(0.5), 0.0], atol=1e-6)
    assert sim[3, 3] == 0.0
    np.testing.assert_allclose(sim, sim.T)


def test_top_k_excludes_and_orders() -> None:
    sims = np.array([0.1, 0.9, 0.5, 0.95, 0.7])
    ids, vals = top_k(sims, 3, exclude=np.array([False, False, False, True, False]))
    assert ids.tolist() == [1, 4, 2]
    np.testing.assert_allclose(vals, [0.9, 0.7, 0.5])


def test_build_clique_takes_submatrices() -> None:
    sim = np.arange(25, dtype=np.float32).reshape(5, 5)
    labels = np.eye(5, dtype=bool)
    clique = build_clique(3, [0, 4], sim, labels)
    assert clique.query == 3 and clique.candidates.tolist() == [0, 4] and len(clique) == 3
    assert clique.similarity[0].tolist() == [18.0, 15.0, 19.0]
    assert clique.labels is not None and clique.labels.diagonal().all()


def test_retrieval_cliques_respect_recent_window_and_sequences() -> None:
    rng = np.random.default_rng(0)
    desc = rng.normal(size=(40, 8))
    seq = np.repeat([0, 1], 20)
    rule = RetrievalConfig(retrieval_ratio=0.1, min_neighbours=3, max_neighbours=3, exclude_recent=5)
    cliques = retrieval_cliques(desc, rule, sequence_ids=seq)
    assert len(cliques) == 40
    for clique in cliques:
        q = clique.query
        assert len(clique) == 4
        for c in clique.candidates:
            assert seq[c] != seq[q] or abs(int(c) - q) > 5
        sims = cosine_similarity(desc[[q]], desc[clique.candidates])[0]
        assert np.all(np.diff(sims) <= 1e-6)  # best first
    intra = retrieval_cliques(
        desc, RetrievalConfig(min_neighbours=3, exclude_recent=5), sequence_ids=seq, inter_sequence=False
    )
    assert all(np.all(seq[c.nodes] == seq[c.query]) for c in intra)


def test_causal_cliques_only_look_back() -> None:
    desc = np.random.default_rng(1).normal(size=(30, 8))
    cliques = retrieval_cliques(desc, RetrievalConfig(min_neighbours=4, exclude_recent=3), causal=True)
    assert [c.query for c in cliques] == list(range(4, 30))
    assert all(np.all(c.candidates < c.query - 3) for c in cliques)
    assert len(cliques[0]) == 2 and len(cliques[-1]) == 5
