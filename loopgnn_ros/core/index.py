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

__all__ = ["RetrievalConfig", "VladIndex", "neighbour_count"]

I64 = npt.NDArray[np.int64]
F32 = npt.NDArray[np.float32]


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


def neighbour_count(n_keyframes: int, config: RetrievalConfig) -> int:
    """Return ``clip(round(ratio * n), min, max)``: the neighbourhood size for a map of ``n`` keyframes."""
    wanted = round(config.retrieval_ratio * n_keyframes)
    return int(min(max(wanted, config.min_neighbours), config.max_neighbours))


class VladIndex:
    """Incremental database of L2-normalised global descriptors, queried by cosine similarity."""

    def __init__(
        self,
        dim: int,
        config: RetrievalConfig = RetrievalConfig(),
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

    def _searchable(self, stamp_ns: int | None) -> int:
        """Return how many of the oldest keyframes lie outside the recent window of the query."""
        end = max(self._size - self.config.exclude_recent, 0)
        if stamp_ns is not None and self.config.exclude_recent_s > 0.0 and end > 0:
            limit = stamp_ns - round(self.config.exclude_recent_s * 1e9)
            # stamps need not be sorted strictly: count the prefix that is old enough
            end = min(end, int(np.searchsorted(np.maximum.accumulate(self._stamps[:end]), limit, "right")))
        return end

    def query(
        self, descriptor: np.ndarray, *, stamp_ns: int | None = None, k: int | None = None
    ) -> tuple[I64, F32]:
        """Return the ids and cosine similarities of the most similar past keyframes, best first.

        The most recent ``exclude_recent`` keyframes, and those within ``exclude_recent_s`` seconds before
        ``stamp_ns``, are never returned. ``K = clip(round(ratio * len), min, max)`` unless ``k`` is given;
        fewer are returned when fewer are searchable.
        """
        vec = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if vec.shape[0] != self.dim:
            raise ValueError(f"query has dimension {vec.shape[0]}, the index holds {self.dim}")
        end = self._searchable(stamp_ns)
        count = neighbour_count(self._size, self.config) if k is None else int(k)
        count = min(count, end)
        if count <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        rows, sims = self._candidates(vec, end, count)
        top = np.argpartition(-sims, count - 1)[:count] if count < len(rows) else np.arange(len(rows))
        # best first; ties broken by the older keyframe
        top = top[np.lexsort((rows[top], -sims[top]))]
        return self._ids[rows[top]].copy(), sims[top].astype(np.float32)

    def _candidates(self, vec: F32, end: int, count: int) -> tuple[I64, F32]:
        """Return candidate rows among the first ``end`` and their exact cosine similarities."""
        shortlist = max(self._shortlist, 10 * count)
        if self._projection is None or end <= shortlist:
            return np.arange(end, dtype=np.int64), self._matrix[:end] @ vec
        coarse = self._coarse[:end] @ (vec @ self._projection)
        rows = np.sort(np.argpartition(-coarse, shortlist - 1)[:shortlist]).astype(np.int64)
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
