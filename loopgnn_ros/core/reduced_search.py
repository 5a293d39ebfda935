"""Search in the vocabulary's PCA space with faiss, the part of the index that stays flat as the map grows.

Used by :class:`~loopgnn_ros.core.index.VladIndex` when ``RetrievalConfig.search`` is not ``exact``.

Rows are projected (:class:`~loopgnn_ros.core.projection.VladProjection`, unit L2) and added to a faiss
inner-product index one keyframe at a time; faiss ids are the index's row numbers. Kinds:

- ``flat``: exact inner product on float32 rows (``IndexFlatIP``);
- ``sq16``: exact search on float16 rows (``IndexScalarQuantizer``, half the memory read per query);
- ``sq8``: 8 bits per dimension (a quarter of the memory read), each dimension's range set from the PCA's
  variances (:func:`sq8_training_rows`), so the index needs no data to start; the re-rank by the exact raw
  cosine decides the order, the quantisation only which rows reach the shortlist;
- ``hnsw``: approximate graph search (``IndexHNSWFlat``) for maps beyond ~100k keyframes.

A query only sees the rows ``[0, end)``, the recent window being a suffix of the map, and asks for enough
results that the ineligible rows cannot crowd out the wanted ones. A short suffix (at most
:data:`SUFFIX_FILTERED` rows, the usual ``exclude_recent`` window) is searched with the rest and filtered out
afterwards; only a longer one is excluded inside faiss by an ``IDSelectorRange``, whose per-row check makes
faiss's scalar-quantizer scan ~1.6x slower (``sq8`` at 50k rows: 4.3 against 2.7 ms).
"""

from __future__ import annotations

import faiss
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.projection import VladProjection

__all__ = ["SEARCH_KINDS", "SUFFIX_FILTERED", "ReducedSearch", "sq8_training_rows"]

#: faiss index kinds of the reduced-space search
SEARCH_KINDS = ("flat", "sq16", "sq8", "hnsw")

#: longest ineligible suffix of the map that is searched and filtered out rather than excluded in faiss
SUFFIX_FILTERED = 256

I64 = npt.NDArray[np.int64]
F32 = npt.NDArray[np.float32]


def sq8_training_rows(projection: VladProjection, n: int = 20_000, seed: int = 0) -> F32:
    """Return unit rows spread as projected VLAD rows are (Gaussian with the PCA's variances, normalised).

    ``sq8`` sets each dimension's 8-bit range from them: about 4 standard deviations either side.
    """
    variances = np.asarray(projection.eigenvalues, dtype=np.float64)
    if projection.whiten:  # whitened directions have (about) unit variance, shrunk by the floor
        variances = np.ones_like(variances)
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, projection.dim)) * np.sqrt(np.maximum(variances, 1e-12))
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    return np.ascontiguousarray(rows, dtype=np.float32)


class ReducedSearch:
    """An incremental faiss index of projected VLAD rows.

    Args:
        projection: the vocabulary's PCA.
        kind: one of :data:`SEARCH_KINDS`.
        hnsw_m: graph degree of ``hnsw``.
        hnsw_ef: search depth of ``hnsw`` (at least the number of results asked for).
    """

    def __init__(
        self, projection: VladProjection, kind: str = "flat", *, hnsw_m: int = 32, hnsw_ef: int = 256
    ):
        if kind not in SEARCH_KINDS:
            raise ValueError(f"unknown search kind {kind!r}: choose one of {', '.join(SEARCH_KINDS)}")
        self.projection = projection
        self.kind = kind
        self.hnsw_ef = int(hnsw_ef)
        dim = projection.dim
        ip = faiss.METRIC_INNER_PRODUCT
        if kind == "flat":
            self._index: faiss.Index = faiss.IndexFlatIP(dim)
        elif kind == "sq16":
            self._index = faiss.IndexScalarQuantizer(dim, faiss.ScalarQuantizer.QT_fp16, ip)
        elif kind == "sq8":
            self._index = faiss.IndexScalarQuantizer(dim, faiss.ScalarQuantizer.QT_8bit, ip)
            self._index.train(sq8_training_rows(projection))
        else:
            self._index = faiss.IndexHNSWFlat(dim, int(hnsw_m), ip)

    def __len__(self) -> int:
        """Return the number of rows added."""
        return int(self._index.ntotal)

    def add(self, rows: npt.ArrayLike) -> None:
        """Project and append ``[N x D]`` raw VLAD rows (or one ``[D]`` row)."""
        projected = self.projection.transform(np.atleast_2d(np.asarray(rows, dtype=np.float32)))
        self._index.add(projected)

    def search(
        self, vec: npt.ArrayLike, end: int, eligible: npt.NDArray[np.bool_], count: int
    ) -> tuple[I64, F32]:
        """Return up to ``count`` eligible rows below ``end`` most similar to ``vec`` and their similarity.

        Rows come best first in the projected space (its cosine); ``eligible[:end]`` masks the rows.
        """
        end = min(int(end), len(self))
        if end <= 0 or count <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        blocked = end - int(np.count_nonzero(eligible[:end]))
        suffix = len(self) - end
        filtered = suffix <= SUFFIX_FILTERED
        want = min(int(count) + blocked + (suffix if filtered else 0), len(self) if filtered else end)
        query = self.projection.transform(np.asarray(vec, dtype=np.float32).reshape(1, -1))
        if self.kind == "hnsw":
            hnsw = faiss.SearchParametersHNSW()
            hnsw.efSearch = max(self.hnsw_ef, want)
            params: faiss.SearchParameters = hnsw
        else:
            params = faiss.SearchParameters()
        if not filtered:
            params.sel = faiss.IDSelectorRange(0, end)
        sims, rows = self._index.search(query, want, params=params)
        rows, sims = rows[0].astype(np.int64), sims[0].astype(np.float32)
        keep = (rows >= 0) & (rows < end)
        keep[keep] = eligible[rows[keep]]
        return rows[keep][:count], sims[keep][:count]
