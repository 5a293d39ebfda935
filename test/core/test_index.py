import numpy as np
import pytest

from loopgnn_ros.core.index import RetrievalConfig, VladIndex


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


def test_coarse_two_stage_finds_planted_neighbours_with_exact_sims():
    rng = np.random.default_rng(4)
    d, n = 512, 3000
    x = _unit(rng, n, d)
    # plant 8 near-duplicates of the query among random entries
    query = x[0]
    planted = np.arange(100, 2900, 350)
    noisy = query[None] + 0.8 * _unit(rng, len(planted), d)
    x[planted] = noisy / np.linalg.norm(noisy, axis=1, keepdims=True)
    cfg = RetrievalConfig(exclude_recent=0, min_neighbours=8, max_neighbours=8)
    exact, coarse = VladIndex(d, cfg), VladIndex(d, cfg, coarse_dim=64, shortlist=100)
    for i in range(1, n):
        exact.add(i, i, x[i])
        coarse.add(i, i, x[i])
    ids_e, sims_e = exact.query(query)
    ids_c, sims_c = coarse.query(query)
    np.testing.assert_array_equal(np.sort(ids_e), planted)
    np.testing.assert_array_equal(ids_c, ids_e)
    np.testing.assert_allclose(sims_c, sims_e, atol=1e-6)
    with pytest.raises(ValueError):
        VladIndex(d, cfg, coarse_dim=-1)
