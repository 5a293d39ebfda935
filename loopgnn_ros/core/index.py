"""Incremental global-descriptor database with top-k% cosine retrieval and a recent-keyframe window.

Exact brute force on a preallocated float32 matrix: one matrix-vector product and ``np.argpartition``
per query. Measured on the project's 2-core CPU, numpy matches ``faiss.IndexFlatIP`` for single
queries (both are memory bound: 50k x 4096 float32 is 800 MB read per query), so no faiss dependency
is taken. For very large maps ``coarse_dim`` enables a two-stage search: a seeded random orthonormal
projection (Johnson-Lindenstrauss) scans a small matrix for a shortlist, which is re-ranked with the
exact cosine, so the returned similarities are always exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.settings import setting, validate

__all__ = ["DEFAULT_RETRIEVAL", "RetrievalConfig", "VladIndex", "neighbourhood"]

I64 = npt.NDArray[np.int64]
F32 = npt.NDArray[np.float32]
BOOL = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class RetrievalConfig:
    """How many past keyframes a query retrieves and which recent ones it never sees.

    Attributes:
        retrieval_ratio: fraction of the map retrieved (1% TD2, 2% NCLT in the paper).
        min_neighbours: floor on the number retrieved (20: the shipped GNN was trained on cliques of at
            least 20 neighbours, since our maps are 10-20x smaller than TD2 sequences).
        max_neighbours: cap on the number retrieved (the reference implementation caps at 100).
        exclude_recent: the keyframes just added before the query (by count) are never candidates.
        exclude_recent_s: nor are keyframes within this many seconds before the query stamp.
    """

    retrieval_ratio: float = setting(0.01, "VLAD neighbourhood as a fraction of the map", low=0.0, high=1.0)
    min_neighbours: int = setting(20, "neighbourhood floor (keyframes)", low=1, high=10000)
    max_neighbours: int = setting(100, "neighbourhood cap (keyframes)", low=1, high=10000)
    exclude_recent: int = setting(
        20, "keyframes just before the query that are never candidates", low=0, high=1_000_000
    )
    exclude_recent_s: float = setting(
        0.0, "seconds before the query whose keyframes are never candidates", low=0.0, high=1e9
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.max_neighbours < self.min_neighbours:
            raise ValueError(
                f"need min_neighbours <= max_neighbours, got {self.min_neighbours} and {self.max_neighbours}"
            )

    def eligible(
        self,
        query: int,
        candidates: npt.ArrayLike,
        candidate_stamps_ns: npt.ArrayLike | None = None,
        query_stamp_ns: int | None = None,
    ) -> BOOL:
        """Return the mask of ``candidates`` outside the recent window of ``query``.

        The one rule of the index, training and evaluation: a candidate more than ``exclude_recent``
        positions from the query (positions count keyframes of one sequence in time order) and, when both
        stamps are given and ``exclude_recent_s > 0``, at least ``exclude_recent_s`` seconds from it.
        """
        positions = np.asarray(candidates, dtype=np.int64)
        mask = np.abs(positions - int(query)) > self.exclude_recent
        if candidate_stamps_ns is not None and query_stamp_ns is not None and self.exclude_recent_s > 0:
            stamps = np.asarray(candidate_stamps_ns, dtype=np.int64)
            mask &= np.abs(stamps - int(query_stamp_ns)) >= round(self.exclude_recent_s * 1e9)
        return mask

    def neighbour_count(self, n_database: int, n_eligible: int | None = None) -> int:
        """Return ``clip(round(ratio * n_database), min, max)``, never more than ``n_eligible``.

        ``n_database`` is the size of the database the query searches: the map (the node, the online
        protocol) or the whole sequence or training pool (the paper protocol, training).
        """
        wanted = round(self.retrieval_ratio * n_database)
        count = int(min(max(wanted, self.min_neighbours), self.max_neighbours))
        return count if n_eligible is None else max(0, min(count, int(n_eligible)))


def neighbourhood(
    similarities: npt.ArrayLike,
    query: int,
    config: RetrievalConfig,
    *,
    stamps_ns: npt.ArrayLike | None = None,
    causal: bool = True,
) -> I64:
    """Return the positions one query of a sequence retrieves, best first (ties: the older keyframe).

    Args:
        similarities: ``[N]`` similarity of the query to every keyframe of its sequence.
        query: the query's position in the sequence.
        config: the retrieval rule.
        stamps_ns: ``[N]`` keyframe stamps (for ``exclude_recent_s``), or None.
        causal: search the earlier keyframes only, ``K`` from their number (the node's rule, as
            :class:`VladIndex`); else all keyframes, ``K`` from the sequence length (the paper protocol).
    """
    sims = np.asarray(similarities).reshape(-1)
    size = query if causal else sims.shape[0]
    pool = np.arange(size, dtype=np.int64)
    if pool.size:
        stamps = None if stamps_ns is None else np.asarray(stamps_ns, dtype=np.int64)
        query_stamp = None if stamps is None else int(stamps[query])
        pool = pool[config.eligible(query, pool, None if stamps is None else stamps[pool], query_stamp)]
    k = config.neighbour_count(size, pool.size)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    return pool[np.lexsort((pool, -sims[pool]))[:k]]


DEFAULT_RETRIEVAL = RetrievalConfig()


class VladIndex:
    """Incremental database of L2-normalised global descriptors, queried by cosine similarity."""

    def __init__(
        self,
        dim: int,
        config: RetrievalConfig = DEFAULT_RETRIEVAL,
        initial_capacity: int = 1024,
        *,
        coarse_dim: int = 0,
        shortlist: int = 2000,
        seed: int = 0,
    ):
        """Create an empty index.

        Args:
            dim: descriptor dimension (4096 for 64 x 64 VLAD).
            config: retrieval parameters.
            initial_capacity: preallocated rows (the matrix doubles when full).
            coarse_dim: 0 = exact brute force; else the projected dimension of a two-stage search.
            shortlist: candidates kept by the coarse stage (at least 10 x K) before exact re-ranking.
            seed: seed of the coarse projection.
        """
        if dim <= 0:
            raise ValueError(f"descriptor dimension must be positive, got {dim}")
        if coarse_dim < 0 or shortlist < 1:
            raise ValueError(f"coarse_dim must be >= 0 and shortlist >= 1, got {coarse_dim}, {shortlist}")
        self.dim = int(dim)
        self.config = config
        capacity = max(int(initial_capacity), 1)
        self._matrix = np.zeros((capacity, self.dim), np.float32)
        self._ids = np.zeros(capacity, np.int64)
        self._stamps = np.zeros(capacity, np.int64)
        self._size = 0
        self._shortlist = int(shortlist)
        self._projection: F32 | None = None
        self._coarse = np.zeros((capacity, 0), np.float32)
        if 0 < coarse_dim < self.dim:
            gaussian = np.random.default_rng(seed).standard_normal((self.dim, coarse_dim))
            self._projection = np.linalg.qr(gaussian)[0].astype(np.float32)
            self._coarse = np.zeros((capacity, coarse_dim), np.float32)

    def __len__(self) -> int:
        """Return the number of keyframes in the index."""
        return self._size

    @property
    def ids(self) -> I64:
        """Return the keyframe ids in insertion (= increasing) order."""
        return self._ids[: self._size].copy()

    @property
    def stamps_ns(self) -> I64:
        """Return the keyframe stamps in insertion order."""
        return self._stamps[: self._size].copy()

    def _grow(self) -> None:
        """Double the capacity (amortised O(1) appends)."""
        capacity = 2 * len(self._ids)
        matrix = np.zeros((capacity, self.dim), np.float32)
        matrix[: self._size] = self._matrix[: self._size]
        ids = np.zeros(capacity, np.int64)
        ids[: self._size] = self._ids[: self._size]
        stamps = np.zeros(capacity, np.int64)
        stamps[: self._size] = self._stamps[: self._size]
        self._matrix, self._ids, self._stamps = matrix, ids, stamps
        coarse = np.zeros((capacity, self._coarse.shape[1]), np.float32)
        coarse[: self._size] = self._coarse[: self._size]
        self._coarse = coarse

    def add(self, keyframe_id: int, stamp_ns: int, descriptor: np.ndarray) -> None:
        """Append one keyframe's descriptor; ids must be strictly increasing."""
        vec = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if vec.shape[0] != self.dim:
            raise ValueError(f"descriptor has dimension {vec.shape[0]}, the index holds {self.dim}")
        if self._size and keyframe_id <= self._ids[self._size - 1]:
            raise ValueError(
                f"keyframe ids must be strictly increasing: {keyframe_id} after {self._ids[self._size - 1]}"
            )
        if self._size == len(self._ids):
            self._grow()
        self._matrix[self._size] = vec
        if self._projection is not None:
            self._coarse[self._size] = vec @ self._projection
        self._ids[self._size] = keyframe_id
        self._stamps[self._size] = stamp_ns
        self._size += 1

    def _eligible(self, stamp_ns: int | None) -> BOOL:
        """Return the mask of stored keyframes outside the recent window of a query added next."""
        rows = np.arange(self._size, dtype=np.int64)
        return self.config.eligible(self._size, rows, self._stamps[: self._size], stamp_ns)

    def query(
        self, descriptor: np.ndarray, *, stamp_ns: int | None = None, k: int | None = None
    ) -> tuple[I64, F32]:
        """Return the ids and cosine similarities of the most similar past keyframes, best first.

        Keyframes inside the recent window (:meth:`RetrievalConfig.eligible`: the last ``exclude_recent``
        added, and those within ``exclude_recent_s`` seconds of ``stamp_ns``) are never returned.
        ``K = RetrievalConfig.neighbour_count(len)`` unless ``k`` is given; fewer are returned when fewer
        are eligible.
        """
        vec = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if vec.shape[0] != self.dim:
            raise ValueError(f"query has dimension {vec.shape[0]}, the index holds {self.dim}")
        eligible = self._eligible(stamp_ns)
        n_eligible = int(eligible.sum())
        count = self.config.neighbour_count(self._size) if k is None else int(k)
        count = min(count, n_eligible)
        if count <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        rows, sims = self._candidates(vec, eligible, count)
        top = np.argpartition(-sims, count - 1)[:count] if count < len(rows) else np.arange(len(rows))
        # best first; ties broken by the older keyframe
        top = top[np.lexsort((rows[top], -sims[top]))]
        return self._ids[rows[top]].copy(), sims[top].astype(np.float32)

    def _candidates(self, vec: F32, eligible: BOOL, count: int) -> tuple[I64, F32]:
        """Return eligible candidate rows and their exact cosine similarities.

        The recent window is a suffix of the map when stamps increase, so the scan stops at the last
        eligible row.
        """
        end = int(np.flatnonzero(eligible)[-1]) + 1
        rows = np.flatnonzero(eligible[:end]).astype(np.int64)
        shortlist = max(self._shortlist, 10 * count)
        if self._projection is None or rows.size <= shortlist:
            sims = self._matrix[:end] @ vec
            return rows, sims[rows] if rows.size < end else sims
        coarse = (self._coarse[:end] @ (vec @ self._projection))[rows]
        rows = np.sort(rows[np.argpartition(-coarse, shortlist - 1)[:shortlist]]).astype(np.int64)
        return rows, self._matrix[rows] @ vec

    def _rows(self, ids: Sequence[int]) -> I64:
        """Return the matrix rows of keyframe ids (ids are sorted, so a binary search finds them)."""
        wanted = np.asarray(ids, dtype=np.int64).reshape(-1)
        stored = self._ids[: self._size]
        rows = np.searchsorted(stored, wanted)
        bad = (rows >= self._size) | (stored[np.minimum(rows, max(self._size - 1, 0))] != wanted)
        if self._size == 0 and wanted.size:
            bad = np.ones_like(wanted, dtype=bool)
        if np.any(bad):
            raise KeyError(f"keyframe ids not in the index: {wanted[bad][:10].tolist()}")
        return rows.astype(np.int64)

    def descriptors(self, ids: Sequence[int]) -> F32:
        """Return the ``[K x dim]`` descriptors of the given keyframe ids."""
        return self._matrix[self._rows(ids)].copy()

    def similarity_matrix(self, ids: Sequence[int]) -> F32:
        """Return the ``[K x K]`` cosine similarities of the given keyframes."""
        d = self._matrix[self._rows(ids)]
        return (d @ d.T).astype(np.float32)
