"""The raw VLAD rows of :class:`~loopgnn_ros.core.index.VladIndex`: float32 in NumPy, or float16 in faiss.

float32 rows live in a NumPy matrix that doubles when full (the exact search scans it). float16 rows (a PCA
search's ``raw_dtype: float16``) live in a faiss scalar quantizer (``QT_fp16``), which scores a shortlist
with its SIMD fp16 kernels in place: the rows are never decoded to float32 first, which made the re-rank of a
1000-row shortlist of 4096-D rows ~3× slower.
"""

from __future__ import annotations

import faiss
import numpy as np
import numpy.typing as npt

__all__ = ["RawRows"]

I64 = npt.NDArray[np.int64]
F32 = npt.NDArray[np.float32]


class RawRows:
    """Append-only raw rows with the two reads retrieval needs: rows by number, and cosines with a query.

    Args:
        dim: row dimension.
        dtype: ``float32`` or ``float16``.
        capacity: float32 rows preallocated.
    """

    def __init__(self, dim: int, dtype: str | np.dtype[np.generic], capacity: int = 1024) -> None:
        self.dim = int(dim)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float16):
            raise ValueError(f"raw rows are float32 or float16, not {self.dtype}")
        self._size = 0
        rows = max(int(capacity), 1) if self.dtype == np.float32 else 0
        self._matrix = np.zeros((rows, self.dim), np.float32)
        self._sq: faiss.IndexScalarQuantizer | None = None
        if self.dtype == np.float16:
            self._sq = faiss.IndexScalarQuantizer(
                self.dim, faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_INNER_PRODUCT
            )

    def __len__(self) -> int:
        """Return the number of rows."""
        return self._size

    def extend(self, rows: npt.ArrayLike) -> None:
        """Append ``[N x dim]`` rows."""
        block = np.ascontiguousarray(np.asarray(rows, dtype=np.float32).reshape(-1, self.dim))
        if self._sq is not None:
            self._sq.add(block)
        else:
            end = self._size + len(block)
            if end > len(self._matrix):
                capacity = max(len(self._matrix), 1)
                while capacity < end:
                    capacity *= 2
                grown = np.zeros((capacity, self.dim), np.float32)
                grown[: self._size] = self._matrix[: self._size]
                self._matrix = grown
            self._matrix[self._size : end] = block
        self._size += len(block)

    def get(self, rows: npt.ArrayLike) -> F32:
        """Return the given rows (by number) as float32."""
        wanted = np.asarray(rows, dtype=np.int64).reshape(-1)
        if self._sq is None:
            return self._matrix[wanted]
        if wanted.size == 0:
            return np.zeros((0, self.dim), np.float32)
        decoded: F32 = self._sq.reconstruct_batch(wanted)
        return decoded

    def dot_prefix(self, vec: F32, end: int) -> F32:
        """Return the inner products of ``vec`` with rows ``[0, end)`` (float32 rows: the exact search)."""
        if self._sq is not None:
            raise RuntimeError("float16 rows are searched through a shortlist, not scanned")
        result: F32 = self._matrix[:end] @ vec
        return result

    def cosines(self, vec: F32, rows: I64) -> tuple[I64, F32]:
        """Return ``rows`` and the inner products of ``vec`` with them (float16: in faiss, any order)."""
        if self._sq is None or rows.size == 0:
            return rows, self.get(rows) @ vec
        params = faiss.SearchParameters()
        params.sel = faiss.IDSelectorBatch(rows)
        query = np.ascontiguousarray(vec, np.float32).reshape(1, -1)
        sims, found = self._sq.search(query, len(rows), params=params)
        keep = found[0] >= 0
        return found[0][keep].astype(np.int64), sims[0][keep].astype(np.float32)
