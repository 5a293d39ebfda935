"""The one retrieval rule: the node's index, training cliques and both evaluation protocols agree."""

from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
import pytest

from loopgnn_ros.core.clique import cosine_similarity, retrieval_cliques
from loopgnn_ros.core.index import RetrievalConfig, VladIndex, neighbourhood
from loopgnn_ros.learn.methods import EvalSettings, SequenceData

RULE = RetrievalConfig(
    retrieval_ratio=0.01, min_neighbours=3, max_neighbours=100, exclude_recent=5, exclude_recent_s=0.3
)


def _world(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, 8)).astype(np.float32)
    stamps = np.arange(n, dtype=np.int64) * 100_000_000  # 0.1 s apart
    return x / np.linalg.norm(x, axis=1, keepdims=True), stamps


@dataclass
class _Stamps:
    """The part of a sequence that retrieval reads: its keyframe stamps."""

    name: str
    keyframes: list[SimpleNamespace]

    def __len__(self) -> int:
        return len(self.keyframes)


def _evaluation(x: np.ndarray, stamps: np.ndarray, protocol: str) -> list[np.ndarray]:
    sequence = _Stamps("rule", [SimpleNamespace(stamp_ns=int(s)) for s in stamps])
    n = len(stamps)
    settings = EvalSettings(protocol=protocol, retrieval=RULE)
    data = SequenceData(sequence, settings, np.zeros((n, n), bool))  # type: ignore[arg-type]
    return data.neighbourhoods(cosine_similarity(x))


@pytest.mark.parametrize("n", [10, 1000, 100_000])
def test_index_training_and_evaluation_retrieve_the_same_keyframes(n: int) -> None:
    x, stamps = _world(n)
    query = n - 1
    index = VladIndex(8, RULE, initial_capacity=n)
    for i in range(query):
        index.add(i, int(stamps[i]), x[i])
    node, _ = index.query(x[query], stamp_ns=int(stamps[query]))
    sims = x @ x[query]
    online = neighbourhood(sims, query, RULE, stamps_ns=stamps, causal=True)
    (causal_clique,) = retrieval_cliques(x, RULE, stamps_ns=stamps, queries=[query], causal=True)
    expected = min(max(round(0.01 * query), 3), 100)
    assert node.shape[0] == expected
    np.testing.assert_array_equal(node, online)
    np.testing.assert_array_equal(causal_clique.candidates, online)
    # the paper protocol and training: the whole sequence is the database, both sides of the window
    middle = 1 if n <= 10 else n // 2
    paper = neighbourhood(x @ x[middle], middle, RULE, stamps_ns=stamps, causal=False)
    (clique,) = retrieval_cliques(x, RULE, stamps_ns=stamps, queries=[middle])
    np.testing.assert_array_equal(clique.candidates, paper)
    assert paper.shape[0] == min(max(round(0.01 * n), 3), 100)
    assert np.all(np.abs(paper - middle) > 5)
    if n <= 1000:  # SequenceData holds an N x N loop matrix
        np.testing.assert_array_equal(_evaluation(x, stamps, "online")[query], online)
        np.testing.assert_array_equal(_evaluation(x, stamps, "paper")[middle], paper)


def test_recent_window_counts_positions_and_seconds() -> None:
    stamps = np.array([0, 1, 2, 3, 10, 11], dtype=np.int64) * 10**9
    rule = RetrievalConfig(exclude_recent=1, exclude_recent_s=2.0)
    mask = rule.eligible(5, np.arange(6), stamps, int(stamps[5]))
    assert mask.tolist() == [True, True, True, True, False, False]
    assert RetrievalConfig(exclude_recent=1).eligible(5, np.arange(6)).tolist() == [True] * 4 + [False] * 2
    assert rule.neighbour_count(10_000, 7) == 7


def test_evaluation_searches_the_same_pca_directions_as_the_index() -> None:
    """The offline PCA neighbourhoods use ``pca_dim`` leading directions and the shortlist, as the node."""
    from loopgnn_ros.core.projection import VladProjection

    rng = np.random.default_rng(3)
    n, d = 400, 64
    x = rng.normal(size=(n, d)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    stamps = np.arange(n, dtype=np.int64) * 100_000_000
    projection = VladProjection.fit(x[:200], 48)
    rule = RetrievalConfig(
        min_neighbours=10, max_neighbours=10, exclude_recent=5, search="flat", rerank=30, pca_dim=12
    )
    sequence = _Stamps("pca", [SimpleNamespace(stamp_ns=int(s)) for s in stamps])
    data = SequenceData(sequence, EvalSettings(protocol="online", retrieval=rule), np.zeros((n, n), bool))  # type: ignore[arg-type]
    data.vocabulary = lambda _ext: SimpleNamespace(projection=projection)  # type: ignore[method-assign]
    data.vlad = lambda _ext: x  # type: ignore[method-assign]
    data.similarity = lambda _ext: x @ x.T  # type: ignore[method-assign]
    offline = data.vlad_neighbourhoods("xfeat", rule)
    whole = data.vlad_neighbourhoods("xfeat", replace(rule, pca_dim=0))
    index = VladIndex(d, rule, projection=projection)
    differs = 0
    for q in range(n):
        if q in (150, 250, 399):
            node, _ = index.query(x[q], stamp_ns=int(stamps[q]))
            np.testing.assert_array_equal(offline[q], node)
            differs += int(not np.array_equal(offline[q], whole[q]))
        index.add(q, int(stamps[q]), x[q])
    assert differs  # 12 of 48 directions shortlist other keyframes
