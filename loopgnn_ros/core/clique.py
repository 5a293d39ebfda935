"""Maximum-similarity cliques: retrieval of a query's top-k% keyframes and the clique's edge features.

A clique is the query (row 0) plus its retrieved keyframes, fully connected; the edge feature of
``(i, j)`` is the VLAD cosine similarity of the two keyframes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.index import DEFAULT_RETRIEVAL, RetrievalConfig

__all__ = [
    "Clique",
    "build_clique",
    "cosine_similarity",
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


def cosine_similarity(a: npt.ArrayLike, b: npt.ArrayLike | None = None) -> FloatArray:
    """Return the ``[N x M]`` cosine similarity of the rows of ``a`` and ``b`` (``b = a`` if None).

    Zero rows have similarity 0 to everything; values are clipped to ``[-1, 1]``. The one cosine of the
    detector, training and evaluation.
    """
    x = np.asarray(a, dtype=np.float32)
    y = x if b is None else np.asarray(b, dtype=np.float32)
    xn = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    yn = xn if b is None else y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    return np.clip(xn @ yn.T, -1.0, 1.0).astype(np.float32)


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
    retrieval: RetrievalConfig = DEFAULT_RETRIEVAL,
    *,
    sequence_ids: npt.ArrayLike | None = None,
    stamps_ns: npt.ArrayLike | None = None,
    inter_sequence: bool = True,
    labels: npt.ArrayLike | None = None,
    queries: Sequence[int] | None = None,
    causal: bool = False,
    block: int = 256,
) -> list[Clique]:
    """Build one clique per query by retrieval among the other keyframes of a pool (past and future).

    Eligibility and the neighbourhood size follow ``retrieval`` (:meth:`RetrievalConfig.eligible`
    within the query's own sequence, :meth:`RetrievalConfig.neighbour_count` of the searched database:
    the pool, or its sequence without ``inter_sequence``, or only the earlier keyframes when ``causal``).

    Args:
        descriptors: ``[N x V]`` global (VLAD) descriptors of a pool of keyframes, in time order per sequence.
        retrieval: the retrieval rule (ratio, floor, cap, recent window).
        sequence_ids: ``[N]`` sequence of each keyframe (all one sequence if None).
        stamps_ns: ``[N]`` keyframe stamps for the recent window in seconds (ignored if None).
        inter_sequence: allow candidates from other sequences of the pool.
        labels: ``[N x N]`` ground-truth loop matrix to attach to the cliques.
        queries: keyframe indices to build cliques for (all if None).
        causal: only earlier keyframes of the query's sequence are candidates (the online protocol).
        block: queries whose similarity rows are computed at once (bounds memory to ``block x N``).
    """
    x = np.asarray(descriptors, dtype=np.float32)
    unit = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    n = unit.shape[0]
    seq = np.zeros(n, dtype=np.int64) if sequence_ids is None else np.asarray(sequence_ids, dtype=np.int64)
    stamps = None if stamps_ns is None else np.asarray(stamps_ns, dtype=np.int64)
    position = np.zeros(n, dtype=np.int64)
    for s in np.unique(seq):
        members = np.flatnonzero(seq == s)
        position[members] = np.arange(members.shape[0])
    wanted = np.arange(n) if queries is None else np.asarray(queries, dtype=np.int64)
    cliques = []
    for start in range(0, wanted.shape[0], max(block, 1)):
        chunk = wanted[start : start + max(block, 1)]
        rows = np.clip(unit[chunk] @ unit.T, -1.0, 1.0)
        for q, sims in zip(chunk.tolist(), rows, strict=True):
            same = seq == seq[q]
            database = same.copy() if not inter_sequence else np.ones(n, dtype=bool)
            if causal:
                database &= ~same | (position < position[q])
            stamp = None if stamps is None else stamps[same]
            query_stamp = None if stamps is None else int(stamps[q])
            eligible = database.copy()
            eligible[same] &= retrieval.eligible(position[q], position[same], stamp, query_stamp)
            k = retrieval.neighbour_count(int(database.sum()), int(eligible.sum()))
            ids, _ = top_k(sims, k, ~eligible)
            if ids.shape[0]:
                cliques.append(_clique(q, ids, unit, labels))
    return cliques


def _clique(query: int, candidates: IntArray, unit: FloatArray, labels: npt.ArrayLike | None) -> Clique:
    """Build a clique from L2-normalised descriptors (edge features: their clipped cosine)."""
    nodes = np.concatenate([[query], candidates]).astype(np.int64)
    sim = np.clip(unit[nodes] @ unit[nodes].T, -1.0, 1.0).astype(np.float32)
    lab = None if labels is None else np.asarray(labels, dtype=bool)[np.ix_(nodes, nodes)]
    return Clique(nodes=nodes, similarity=sim, labels=lab)
