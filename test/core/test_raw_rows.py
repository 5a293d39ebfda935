"""Raw VLAD rows: float16 rows scored in faiss give the cosines of the float16-rounded rows."""

from __future__ import annotations

import numpy as np
import pytest

from loopgnn_ros.core.raw_rows import RawRows


def _rows(n: int, d: int, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_rows_and_cosines_are_those_of_the_stored_precision(dtype: str) -> None:
    x = _rows(300, 128)
    store = RawRows(128, dtype, capacity=4)  # grows past its capacity
    store.extend(x[:5])
    store.extend(x[5:])
    assert len(store) == 300
    stored = x.astype(dtype).astype(np.float32)
    np.testing.assert_array_equal(store.get([0, 17, 299]), stored[[0, 17, 299]])
    query = _rows(1, 128, seed=1)[0]
    wanted = np.array([3, 250, 17, 40, 41], np.int64)
    rows, sims = store.cosines(query, wanted)
    assert sorted(rows.tolist()) == sorted(wanted.tolist())
    np.testing.assert_allclose(sims, stored[rows] @ query, atol=1e-6)
    empty_rows, empty = store.cosines(query, np.zeros(0, np.int64))
    assert empty_rows.size == empty.size == 0


def test_float16_rows_are_not_scanned_and_other_dtypes_are_refused() -> None:
    store = RawRows(8, "float16")
    store.extend(_rows(3, 8))
    with pytest.raises(RuntimeError, match="shortlist"):
        store.dot_prefix(np.ones(8, np.float32), 3)
    with pytest.raises(ValueError, match="float32 or float16"):
        RawRows(8, "float64")
