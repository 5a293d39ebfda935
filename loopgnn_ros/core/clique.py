"""Maximum-similarity cliques: retrieval of a query's top-k% keyframes and the clique's edge features.

A clique is the query (row 0) plus its retrieved keyframes, fully connected; the edge feature of
``(i, j)`` is the VLAD cosine similarity of the two keyframes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "Clique",
    "build_clique",
    "cosine_similarity",
    "neighbourhood_size",
    "retrieval_cliques",
    "top_k",
]

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Clique:
    """A query and its retrieved keyframes.

    Attributes:
        nodes: ``[M]`` keyframe indices (into the descriptor array the clique was built from); ``nodes[0]``
            is the query.
        similarity: ``[M x M]`` VLAD cosine similarity (the edge features).
        labels: ``[M x M]`` ground-truth loop labels of every clique edge, or None.
    """

    nodes: IntArray
    similarity: FloatArray
    labels: BoolArray | None = None

    @property
    def query(self) -> int:
        """Return the query keyframe index."""
        return int(self.nodes[0])

    @property
    def candidates(self) -> IntArray:
        """Return the ``[K]`` retrieved keyframe indices, best first."""
        return self.nodes[1:]

    def __len__(self) -> int:
        """Return the number of nodes ``K + 1``."""
        return int(self.nodes.shape[0])


def neighbourhood_size(
    n_database: int, ratio: float, min_neighbours: int = 5, max_neighbours: int = 100
) -> int:
    """Return ``clip(round(ratio * n_database), min, max)``, never more than ``n_database``."""
    k = int(np.clip(round(ratio * n_database), min_neighbours, max_neighbours))
    return max(0, min(k, n_database))


def cosine_similarity(a: npt.ArrayLike, b: npt.ArrayLike | None = None) -> FloatArray:
    """Return the ``[N x M]`` cosine similarity of the rows of ``a`` and ``b`` (``b = a`` if None).

    Zero rows have similarity 0 to everything.
    """
    x = np.asarray(a, dtype=np.float32)
    y = x if b is None else np.asarray(b, dtype=np.float32)
    xn = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    yn = xn if b is None else y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    return np.asarray(xn @ yn.T, dtype=np.float32)


def top_k(
    similarity: npt.ArrayLike, k: int, exclude: npt.ArrayLike | None = None
) -> tuple[IntArray, FloatArray]:
    """Return the indices and values of the ``k`` highest similarities, best first (stable on ties).

    Args:
        similarity: ``[N]`` similarities of one query to a database.
        k: number to keep (fewer if fewer are eligible).
        exclude: ``[N]`` bool, True where an entry may not be returned.
    """
    sims = np.asarray(similarity, dtype=np.float32).reshape(-1)
    eligible = np.ones(sims.shape[0], dtype=bool) if exclude is None else ~np.asarray(exclude, dtype=bool)
    idx = np.flatnonzero(eligible)
    order = idx[np.argsort(-sims[idx], kind="stable")[: max(0, k)]]
    return order.astype(np.int64), sims[order]


def build_clique(
    query: int,
    candidates: Sequence[int] | IntArray,
    similarity: npt.ArrayLike,
    labels: npt.ArrayLike | None = None,
) -> Clique:
    """Build the clique of ``query`` and ``candidates`` from full ``[N x N]`` similarity (and labels)."""
    nodes = np.concatenate([[query], np.asarray(candidates, dtype=np.int64)]).astype(np.int64)
    sim = np.asarray(similarity, dtype=np.float32)[np.ix_(nodes, nodes)]
    lab = None if labels is None else np.asarray(labels, dtype=bool)[np.ix_(nodes, nodes)]
    return Clique(nodes=nodes, similarity=sim.copy(), labels=lab)


def retrieval_cliques(
    descriptors: npt.ArrayLike,
    *,
    ratio: float = 0.01,
    min_neighbours: int = 5,
    max_neighbours: int = 100,
    exclude_recent: int = 20,
    sequence_ids: npt.ArrayLike | None = None,
    inter_sequence: bool = True,
    labels: npt.ArrayLike | None = None,
    queries: Sequence[int] | None = None,
    causal: bool = False,
) -> list[Clique]:
    """Build one clique per query by retrieval among all other keyframes (past and future).

    Args:
        descriptors: ``[N x V]`` global (VLAD) descriptors of a pool of keyframes, in time order per sequence.
        ratio: neighbourhood size as a fraction of the eligible database.
        min_neighbours: floor of the neighbourhood size.
        max_neighbours: cap of the neighbourhood size.
        exclude_recent: keyframes of the same sequence within this many indices of the query are never
            candidates.
        sequence_ids: ``[N]`` sequence of each keyframe (all one sequence if None).
        inter_sequence: allow candidates from other sequences of the pool.
        labels: ``[N x N]`` ground-truth loop matrix to attach to the cliques.
        queries: keyframe indices to build cliques for (all if None).
        causal: only earlier keyframes of the query's sequence are candidates (the online protocol).
    """
    sim = cosine_similarity(descriptors)
    n = sim.shape[0]
    seq = np.zeros(n, dtype=np.int64) if sequence_ids is None else np.asarray(sequence_ids, dtype=np.int64)
    position = np.zeros(n, dtype=np.int64)
    for s in np.unique(seq):
        members = np.flatnonzero(seq == s)
        position[members] = np.arange(members.shape[0])
    cliques = []
    for q in range(n) if queries is None else queries:
        same = seq == seq[q]
        exclude = same & (np.abs(position - position[q]) <= exclude_recent)
        if not inter_sequence:
            exclude |= ~same
        if causal:
            exclude |= same & (position > position[q])
        k = neighbourhood_size(int((~exclude).sum()), ratio, min_neighbours, max_neighbours)
        ids, _ = top_k(sim[q], k, exclude)
        if ids.shape[0]:
            cliques.append(build_clique(q, ids, sim, labels))
    return cliques
