"""Incremental global-descriptor database with top-k% cosine retrieval and a recent-keyframe window.

``RetrievalConfig.search`` chooses where neighbours are searched:

- ``exact``: brute force on the raw VLAD rows, one matrix-vector product and ``np.argpartition`` per
  query. Memory bound: 50k x 4096 float32 is 800 MB read per query.
- ``sq8`` (default) | ``flat`` | ``sq16`` | ``hnsw``: faiss in the vocabulary's PCA space
  (:mod:`loopgnn_ros.core.reduced_search`), its 128 leading directions (``pca_dim``) instead of 4096-D.
  With ``rerank > 0`` (default 1000) a shortlist of that many is re-ranked by the exact raw cosine, so the
  returned similarities are exact and the neighbourhood is the exact one unless the shortlist missed some
  of it. ``sq8``'s 8-bit rows only choose the shortlist (0.99 of ``flat``'s exact top-K in the same space
  at 50k), in a quarter of ``flat``'s memory read; a map no larger than the shortlist is re-ranked whole,
  whatever the kind.

The raw rows are always kept (the GNN's edge input is their cosine, :meth:`VladIndex.descriptors`), as
float32 or, with a PCA search, float16 (``raw_dtype``: half the RAM).
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.raw_rows import RawRows
from loopgnn_ros.core.settings import setting, validate

if TYPE_CHECKING:
    from loopgnn_ros.core.projection import VladProjection
    from loopgnn_ros.core.reduced_search import ReducedSearch

_LOG = logging.getLogger(__name__)

__all__ = ["DEFAULT_RETRIEVAL", "RAW_DTYPES", "SEARCHES", "RetrievalConfig", "VladIndex", "neighbourhood"]

#: values of ``RetrievalConfig.raw_dtype``
RAW_DTYPES = ("float32", "float16")
#: values of ``RetrievalConfig.search``: the exact raw search, then the faiss kinds in PCA space
SEARCHES = ("exact", "flat", "sq16", "sq8", "hnsw")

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
        search: ``exact`` raw-VLAD brute force, or a faiss index kind in the vocabulary's PCA space
            (default ``sq8``; a vocabulary without a PCA falls back to ``exact``, :meth:`for_projection`).
        rerank: with a PCA search, re-rank a shortlist of this many by the exact raw cosine (0 = rank by
            the PCA cosine; at least ``K`` are always shortlisted). The default 1000 recalls 0.999 of the
            exact raw neighbourhood on a 4.5k-keyframe map of real features (300: 0.97; PCA alone: 0.54).
        raw_dtype: precision of the raw rows kept in RAM with a PCA search (edge cosines move by < 3e-5
            in float16); the exact search keeps float32 rows (its scan is a float32 product).
        pca_dim: a PCA search uses at most this many leading directions of the vocabulary's PCA (0 = all;
            a PCA with fewer directions is searched whole). The default 128 of the shipped 256 reads half
            the codes per query; it recalls 0.996 of the exact raw top-100 on a 4.4k-keyframe map of real
            features (all 256: 0.998; README "Fewer PCA directions").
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

    search: str = setting("sq8", "exact raw-VLAD search, or faiss in the PCA space", choices=SEARCHES)
    rerank: int = setting(
        1000, "PCA shortlist re-ranked by the exact raw cosine (0 = rank by PCA cosine)", low=0, high=100000
    )
    raw_dtype: str = setting(
        "float16",
        "precision of the raw VLAD rows in RAM with a PCA search (exact: float32)",
        choices=RAW_DTYPES,
    )
    pca_dim: int = setting(
        128, "leading PCA directions a PCA search uses, at most the PCA's (0 = all)", low=0, high=100000
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.max_neighbours < self.min_neighbours:
            raise ValueError(
                f"need min_neighbours <= max_neighbours, got {self.min_neighbours} and {self.max_neighbours}"
            )

    def searched_projection(self, projection: VladProjection) -> VladProjection:
        """Return the part of the vocabulary's PCA a PCA search uses: its ``pca_dim`` leading directions."""
        return projection.leading(min(self.pca_dim, projection.dim) if self.pca_dim else projection.dim)

    def for_projection(self, projection: VladProjection | None) -> RetrievalConfig:
        """Return these settings, or their exact raw equivalent when there is no PCA to search."""
        if projection is not None or self.search == "exact":
            return self
        return replace(self, search="exact", rerank=0)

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
    """Incremental database of L2-normalised global descriptors, queried by cosine similarity.

    Args:
        dim: descriptor dimension (4096 for 64 x 64 VLAD).
        config: retrieval parameters (``search``, ``rerank`` and ``raw_dtype`` included).
        initial_capacity: preallocated raw rows (the matrix doubles when full).
        projection: the vocabulary's PCA; without one the search is the exact raw one
            (:meth:`RetrievalConfig.for_projection`).

    Raises:
        ValueError: if the dimension is not positive or the projection is for other descriptors.
    """

    def __init__(
        self,
        dim: int,
        config: RetrievalConfig = DEFAULT_RETRIEVAL,
        initial_capacity: int = 1024,
        *,
        projection: VladProjection | None = None,
    ):
        if dim <= 0:
            raise ValueError(f"descriptor dimension must be positive, got {dim}")
        self.dim = int(dim)
        if config.for_projection(projection) is not config:
            _LOG.warning(
                "retrieval.search=%s searches the vocabulary's PCA, but this vocabulary has none: searching "
                "the raw VLAD exactly (refit it with `loopgnn fit-vocab --pca-dim 256`)",
                config.search,
            )
            config = config.for_projection(projection)
        self.config = config
        capacity = max(int(initial_capacity), 1)
        self._dtype = np.dtype(np.float32 if config.search == "exact" else config.raw_dtype)
        self._raw_rows = RawRows(self.dim, self._dtype, capacity)
        self._ids = np.zeros(capacity, np.int64)
        self._stamps = np.zeros(capacity, np.int64)
        self._size = 0
        self._reduced: ReducedSearch | None = None
        if config.search != "exact":
            if projection is None or projection.input_dim != self.dim:
                raise ValueError(
                    f"retrieval.search={config.search} searches the vocabulary's PCA space, but its "
                    f"projection is for {getattr(projection, 'input_dim', 0)}-D rows, not {self.dim}-D"
                )
            from loopgnn_ros.core.reduced_search import ReducedSearch

            self._reduced = ReducedSearch(config.searched_projection(projection), config.search)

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

    def _reserve(self, extra: int) -> None:
        """Grow the capacity (doubling: amortised O(1) appends) to hold ``extra`` more rows."""
        capacity = len(self._ids)
        if self._size + extra <= capacity:
            return
        while capacity < self._size + extra:
            capacity *= 2
        ids = np.zeros(capacity, np.int64)
        ids[: self._size] = self._ids[: self._size]
        stamps = np.zeros(capacity, np.int64)
        stamps[: self._size] = self._stamps[: self._size]
        self._ids, self._stamps = ids, stamps

    def add(self, keyframe_id: int, stamp_ns: int, descriptor: np.ndarray) -> None:
        """Append one keyframe's descriptor; ids must be strictly increasing."""
        vec = np.asarray(descriptor, dtype=np.float32).reshape(1, -1)
        self.extend([keyframe_id], [stamp_ns], vec)

    def extend(self, keyframe_ids: Sequence[int], stamps_ns: Sequence[int], descriptors: np.ndarray) -> None:
        """Append several keyframes at once (a map reload); ids must be strictly increasing."""
        rows = np.asarray(descriptors, dtype=np.float32).reshape(len(keyframe_ids), -1)
        ids = np.asarray(keyframe_ids, dtype=np.int64).reshape(-1)
        if rows.shape[1] != self.dim:
            raise ValueError(f"descriptor has dimension {rows.shape[1]}, the index holds {self.dim}")
        if not ids.size:
            return
        chain = np.r_[self._ids[self._size - 1 : self._size], ids]  # the last stored id, then the new ones
        if np.any(chain[1:] <= chain[:-1]):
            bad = int(np.flatnonzero(chain[1:] <= chain[:-1])[0])
            raise ValueError(f"keyframe ids must be strictly increasing: {chain[bad + 1]} after {chain[bad]}")
        self._reserve(len(ids))
        end = self._size + len(ids)
        self._raw_rows.extend(rows)
        self._ids[self._size : end] = ids
        self._stamps[self._size : end] = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        if self._reduced is not None:
            self._reduced.add(rows)
        self._size = end

    def extend_from(self, rows: Iterable[tuple[int, int, np.ndarray]], batch: int = 1024) -> tuple[int, int]:
        """Append ``(keyframe_id, stamp_ns, descriptor)`` rows in batches (a map reload).

        Returns:
            the number of rows added and the last one's stamp (0 when none).
        """
        count, last_stamp, chunk = 0, 0, []
        for row in itertools.chain(rows, [None]):
            if row is not None:
                chunk.append(row)
            if chunk and (row is None or len(chunk) == batch):
                ids, stamps, vectors = zip(*chunk, strict=True)
                self.extend(list(ids), list(stamps), np.stack(vectors))
                count, last_stamp, chunk = count + len(chunk), int(stamps[-1]), []
        return count, last_stamp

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
        are eligible. The similarities are raw cosines, except for a PCA search without ``rerank``
        (then PCA cosines, the order searched).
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
        count = min(count, len(rows))
        top = np.argpartition(-sims, count - 1)[:count] if count < len(rows) else np.arange(len(rows))
        # best first; ties broken by the older keyframe
        top = top[np.lexsort((rows[top], -sims[top]))]
        return self._ids[rows[top]].copy(), sims[top].astype(np.float32)

    def _candidates(self, vec: F32, eligible: BOOL, count: int) -> tuple[I64, F32]:
        """Return eligible candidate rows and their similarities (raw or PCA cosine, see :meth:`query`).

        The recent window is a suffix of the map when stamps increase, so the scan stops at the last
        eligible row.
        """
        end = int(np.flatnonzero(eligible)[-1]) + 1
        if self._reduced is None:
            rows = np.flatnonzero(eligible[:end]).astype(np.int64)
            sims = self._raw_rows.dot_prefix(vec, end)
            return rows, sims[rows] if rows.size < end else sims
        if self.config.rerank and int(eligible[:end].sum()) <= self.config.rerank:
            # the shortlist would hold every eligible row: re-rank them all without the search
            return self._raw_rows.cosines(vec, np.flatnonzero(eligible[:end]).astype(np.int64))
        rows, sims = self._reduced.search(vec, end, eligible, max(count, self.config.rerank))
        if self.config.rerank:
            return self._raw_rows.cosines(vec, rows)
        return rows, sims

    def _raw(self, rows: I64) -> F32:
        """Return raw rows as float32."""
        return self._raw_rows.get(rows)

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
        """Return the ``[K x dim]`` raw float32 descriptors of the given keyframe ids."""
        return self._raw(self._rows(ids)).astype(np.float32, copy=False)

    def similarity_matrix(self, ids: Sequence[int]) -> F32:
        """Return the ``[K x K]`` raw cosine similarities of the given keyframes."""
        d = self._raw(self._rows(ids))
        return (d @ d.T).astype(np.float32)
