from dataclasses import replace

import numpy as np
import pytest

from loopgnn_ros.core.index import RetrievalConfig, VladIndex
from loopgnn_ros.core.projection import VladProjection
from loopgnn_ros.core.reduced_search import SUFFIX_FILTERED


def _unit(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_neighbour_count_floor_and_cap():
    cfg = RetrievalConfig(retrieval_ratio=0.01, min_neighbours=5, max_neighbours=100)
    assert cfg.neighbour_count(100) == 5
    assert cfg.neighbour_count(1000) == 10
    assert cfg.neighbour_count(50_000) == 100


def test_query_orders_by_cosine_and_returns_ids():
    rng = np.random.default_rng(0)
    x = _unit(rng, 50, 16)
    idx = VladIndex(16, RetrievalConfig(exclude_recent=0, min_neighbours=7), initial_capacity=3)
    for i in range(50):
        idx.add(100 + 3 * i, i * 10**9, x[i])
    assert len(idx) == 50
    np.testing.assert_array_equal(idx.ids, 100 + 3 * np.arange(50))
    ids, sims = idx.query(x[10])
    assert len(ids) == 7 and ids.dtype == np.int64 and sims.dtype == np.float32
    expected = np.argsort(-(x @ x[10]))[:7]
    np.testing.assert_array_equal(ids, 100 + 3 * expected)
    assert ids[0] == 130 and sims[0] == pytest.approx(1.0, abs=1e-5)
    assert np.all(np.diff(sims) <= 0)
    ids3, _ = idx.query(x[10], k=3)
    np.testing.assert_array_equal(ids3, ids[:3])


def test_recent_window_by_count_and_time():
    rng = np.random.default_rng(1)
    x = _unit(rng, 30, 8)
    idx = VladIndex(8, RetrievalConfig(exclude_recent=5, min_neighbours=100, max_neighbours=100))
    for i in range(30):
        idx.add(i, i * 10**9, x[i])
    ids, _ = idx.query(x[29])
    assert sorted(ids.tolist()) == list(range(25))  # the 5 most recent never come back
    timed = VladIndex(
        8, RetrievalConfig(exclude_recent=0, exclude_recent_s=10.0, min_neighbours=100, max_neighbours=100)
    )
    for i in range(30):
        timed.add(i, i * 10**9, x[i])
    ids, _ = timed.query(x[29], stamp_ns=30 * 10**9)
    assert sorted(ids.tolist()) == list(range(21))  # stamps <= 20 s
    both = VladIndex(
        8, RetrievalConfig(exclude_recent=15, exclude_recent_s=10.0, min_neighbours=100, max_neighbours=100)
    )
    for i in range(30):
        both.add(i, i * 10**9, x[i])
    assert sorted(both.query(x[0], stamp_ns=30 * 10**9)[0].tolist()) == list(range(15))
    # too few old keyframes: empty result, no error
    small = VladIndex(8, RetrievalConfig(exclude_recent=20))
    small.add(0, 0, x[0])
    ids, sims = small.query(x[0])
    assert ids.shape == (0,) and sims.shape == (0,)


def test_descriptors_and_similarity_matrix():
    rng = np.random.default_rng(2)
    x = _unit(rng, 10, 4)
    idx = VladIndex(4)
    for i in range(10):
        idx.add(2 * i, i, x[i])
    np.testing.assert_allclose(idx.descriptors([4, 0]), x[[2, 0]])
    sim = idx.similarity_matrix([0, 6, 18])
    np.testing.assert_allclose(sim, x[[0, 3, 9]] @ x[[0, 3, 9]].T, atol=1e-6)
    with pytest.raises(KeyError):
        idx.descriptors([3])


def test_rejects_bad_input():
    idx = VladIndex(4)
    idx.add(5, 0, np.ones(4) / 2)
    with pytest.raises(ValueError, match="increasing"):
        idx.add(5, 1, np.ones(4) / 2)
    with pytest.raises(ValueError, match="dimension"):
        idx.add(6, 1, np.ones(3))
    with pytest.raises(ValueError, match="dimension"):
        idx.query(np.ones(5))
    with pytest.raises(ValueError):
        RetrievalConfig(min_neighbours=10, max_neighbours=5)


def test_growth_keeps_content():
    rng = np.random.default_rng(3)
    x = _unit(rng, 1000, 32)
    idx = VladIndex(32, RetrievalConfig(exclude_recent=0, min_neighbours=5), initial_capacity=1)
    for i in range(1000):
        idx.add(i, i, x[i])
    np.testing.assert_array_equal(idx.descriptors(range(1000)), x)
    ids, _ = idx.query(x[500])
    assert ids[0] == 500 and len(ids) == 10


def _pca_index(d: int, n: int, cfg: RetrievalConfig, seed: int = 4):
    """Return rows, the fitted projection and an index of them under ``cfg``."""
    rng = np.random.default_rng(seed)
    x = _unit(rng, n, d)
    projection = VladProjection.fit(x[:200], 48)
    index = VladIndex(d, cfg, initial_capacity=7, projection=projection)
    for i in range(n):
        index.add(i, i * 10**9, x[i])
    return x, projection, index


@pytest.mark.parametrize("search", ["flat", "sq16", "sq8", "hnsw"])
@pytest.mark.parametrize("recent", [15, SUFFIX_FILTERED + 44])  # filtered after the search | a faiss selector
def test_faiss_search_equals_exact_numpy_search_in_the_pca_space(search, recent):
    d, n = 64, 600
    cfg = RetrievalConfig(
        exclude_recent=recent, min_neighbours=25, max_neighbours=25, search=search, rerank=0
    )
    x, projection, index = _pca_index(d, n, cfg)
    y = projection.transform(x)
    for q in (3, 41, 250, 599):  # 599 (and 250 for the long window) is a row of the recent window itself
        query = x[q] + 0.1 * np.random.default_rng(q).standard_normal(d).astype(np.float32)
        ids, sims = index.query(query)
        assert len(ids) == 25 and ids.max() < n - recent
        # the known answer: numpy brute force on the projected rows outside the recent window
        exact = y[: n - recent] @ projection.transform(query)
        order = np.lexsort((np.arange(n - recent), -exact))[:25]
        if search == "sq8":  # 8-bit rows: the order is the codes', the similarities agree to 2e-2
            assert len(set(ids.tolist()) & set(order.tolist())) >= 22
            np.testing.assert_allclose(sims, exact[ids], atol=2e-2)
            continue
        if search == "sq16":  # float16 rows: near-ties may swap, the similarities agree to 1e-3
            np.testing.assert_allclose(sims, exact[ids], atol=1e-3)
            np.testing.assert_allclose(sims, exact[order], atol=1e-3)
        else:
            np.testing.assert_array_equal(ids, order)
            np.testing.assert_allclose(sims, exact[order], atol=1e-5)


def test_sq8_shortlist_reranked_is_the_exact_raw_neighbourhood():
    d, n = 64, 600
    cfg = RetrievalConfig(exclude_recent=15, min_neighbours=25, max_neighbours=25, search="sq8", rerank=150)
    x, _, index = _pca_index(d, n, cfg)
    exact = VladIndex(d, replace(cfg, search="exact", rerank=0, raw_dtype="float32"))
    for i in range(n):
        exact.add(i, i * 10**9, x[i])
    for q in (3, 41, 599):
        query = x[q] + 0.1 * np.random.default_rng(q).standard_normal(d).astype(np.float32)
        (ids, sims), (want, want_sims) = index.query(query), exact.query(query)
        assert set(ids.tolist()) == set(want.tolist())  # 8-bit codes only choose the shortlist ...
        np.testing.assert_allclose(sims, want_sims, atol=2e-3)  # ... (raw rows in float16: near-ties swap)


def test_rerank_returns_the_exact_raw_top_k_with_raw_similarities():
    d, n = 64, 600
    cfg = RetrievalConfig(
        exclude_recent=5, min_neighbours=10, max_neighbours=10, search="exact", rerank=0, raw_dtype="float32"
    )
    x, projection, _ = _pca_index(d, n, cfg)
    exact = VladIndex(d, cfg)
    full = VladIndex(d, replace(cfg, search="flat", rerank=600), projection=projection)
    half = VladIndex(d, replace(cfg, search="flat", rerank=600, raw_dtype="float16"), projection=projection)
    for i in range(n):
        exact.add(i, i, x[i])
        full.add(i, i, x[i])
        half.add(i, i, x[i])
    for q in (0, 77):
        ids_e, sims_e = exact.query(x[q])
        ids_f, sims_f = full.query(x[q])  # a shortlist of the whole map: re-ranking is the exact search
        np.testing.assert_array_equal(ids_f, ids_e)
        np.testing.assert_allclose(sims_f, sims_e, atol=1e-6)
        ids_h, sims_h = half.query(x[q])  # float16 raw rows: the same similarities to 1e-3
        np.testing.assert_allclose(sims_h, sims_e, atol=1e-3)
        np.testing.assert_allclose(sims_h, x[ids_h] @ x[q], atol=1e-3)
    np.testing.assert_allclose(half.descriptors([5, 9]), x[[5, 9]], atol=1e-3)
    # faiss' fp16 decoder is bit-exact with numpy's conversion
    np.testing.assert_array_equal(half.descriptors([5, 9]), x[[5, 9]].astype(np.float16).astype(np.float32))
    assert half.descriptors([5]).dtype == np.float32


def test_index_built_in_batches_equals_the_incremental_one():
    d, n = 64, 300
    cfg = RetrievalConfig(exclude_recent=5, min_neighbours=10, max_neighbours=10, search="flat")
    x, projection, one_by_one = _pca_index(d, n, cfg)
    batched = VladIndex(d, cfg, projection=projection)
    batched.extend(list(range(150)), [i * 10**9 for i in range(150)], x[:150])
    batched.extend(list(range(150, n)), [i * 10**9 for i in range(150, n)], x[150:])
    for q in range(0, n, 37):
        (ids_a, sims_a), (ids_b, sims_b) = one_by_one.query(x[q]), batched.query(x[q])
        np.testing.assert_array_equal(ids_a, ids_b)
        np.testing.assert_allclose(sims_a, sims_b, atol=1e-6)  # gemm vs gemv rounding
    with pytest.raises(ValueError, match="strictly increasing"):
        batched.extend([n + 1, n], [0, 0], x[:2])


def test_pca_search_without_a_projection_is_the_exact_one_on_float32_rows():
    fallback = VladIndex(16, RetrievalConfig(search="flat", rerank=300, raw_dtype="float16"))
    assert fallback.config == RetrievalConfig(search="exact", rerank=0, raw_dtype="float16")
    fallback.add(0, 0, np.ones(16) / 4)
    assert fallback.descriptors([0]).dtype == np.float32 and fallback._raw_rows.dtype == np.float32
    with pytest.raises(ValueError, match="projection"):
        VladIndex(16, RetrievalConfig(search="flat"), projection=VladProjection.fit(np.eye(40, 20), 4))


def test_rerank_of_a_shortlist_takes_the_raw_top_k_among_the_pca_best():
    d, n = 64, 600
    cfg = RetrievalConfig(exclude_recent=5, min_neighbours=10, max_neighbours=10, search="flat", rerank=30)
    x, projection, index = _pca_index(d, n, replace(cfg, raw_dtype="float32"))
    exact = VladIndex(d, replace(cfg, search="exact", rerank=0, raw_dtype="float32"))
    for i in range(n):
        exact.add(i, i * 10**9, x[i])
    differs = 0
    y = projection.transform(x)
    for q in (0, 77, 400):
        eligible = np.arange(n - 5)  # every row but the 5 just added
        shortlist = eligible[np.argsort(-(y[eligible] @ y[q]), kind="stable")[:30]]
        raw = x[shortlist] @ x[q]
        expected = shortlist[np.lexsort((shortlist, -raw))][:10]
        ids, sims = index.query(x[q])
        np.testing.assert_array_equal(ids, expected)
        np.testing.assert_allclose(sims, x[ids] @ x[q], atol=1e-6)
        differs += int(np.any(ids != exact.query(x[q])[0]))
    assert differs  # the shortlist really was searched: on these rows it misses some of the exact top-K


def test_pca_dim_searches_the_leading_directions_only():
    d, n = 64, 600
    cfg = RetrievalConfig(exclude_recent=5, min_neighbours=10, max_neighbours=10, search="flat", rerank=0)
    x, projection, _ = _pca_index(d, n, cfg)
    leading = projection.leading(12)
    assert projection.leading(projection.dim) is projection and leading.dim == 12
    np.testing.assert_allclose(
        leading.transform(x[:50], normalise=False),
        projection.transform(x[:50], normalise=False)[:, :12],
        atol=1e-5,
    )
    index = VladIndex(d, replace(cfg, pca_dim=12), projection=projection)
    full = VladIndex(d, cfg, projection=projection)
    for i in range(n):
        index.add(i, i * 10**9, x[i])
        full.add(i, i * 10**9, x[i])
    y = leading.transform(x)
    differs = 0
    for q in (0, 77, 400):
        order = np.lexsort((np.arange(n - 5), -(y[: n - 5] @ y[q])))[
            :10
        ]  # brute force in the 12 leading dims
        ids, sims = index.query(x[q])
        np.testing.assert_array_equal(ids, order)
        np.testing.assert_allclose(sims, y[order] @ y[q], atol=1e-5)
        differs += int(np.any(ids != full.query(x[q])[0]))
    assert differs  # 12 of 48 directions rank differently
    # more directions than the PCA has: the whole PCA is searched, as with 0
    assert replace(cfg, pca_dim=49).searched_projection(projection) is projection
    assert replace(cfg, pca_dim=0).searched_projection(projection) is projection
    assert replace(cfg, pca_dim=12).searched_projection(projection).dim == 12
    with pytest.raises(ValueError, match="cannot keep 0"):
        projection.leading(0)
