import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import rotation_error_deg
from loopgnn_ros.core.types import Features
from loopgnn_ros.core.verify import (
    VerificationConfig,
    estimator_iterations,
    mutual_matches,
    top_keypoints,
    verify_many,
    verify_pair,
)

K = np.array([[400.0, 0.0, 256.0], [0.0, 400.0, 256.0], [0.0, 0.0, 1.0]])
R_TRUE = Rotation.from_euler("xyz", [4.0, 15.0, -3.0], degrees=True).as_matrix()
T_TRUE = np.array([1.5, -0.2, 0.5])


def _project(points, k):
    x = points @ k.T
    return x[:, :2] / x[:, 2:]


def _scene(seed, outlier_fraction=0.3, noise_px=0.1, n=500, k_match=K):
    """Matched keypoints of one scene seen by two cameras (p_query = R p_match + t), plus outliers."""
    rng = np.random.default_rng(seed)
    p = np.c_[rng.uniform(-6, 6, n), rng.uniform(-4, 4, n), rng.uniform(5, 20, n)]
    uq = _project(p @ R_TRUE.T + T_TRUE, K)
    um = _project(p, k_match)
    inside = np.all((uq > 0) & (uq < 512) & (um > 0) & (um < 512), axis=1) & (
        (p @ R_TRUE.T + T_TRUE)[:, 2] > 0
    )
    uq, um = uq[inside], um[inside]
    n_out = round(outlier_fraction * len(uq) / (1 - outlier_fraction))
    uq = np.vstack([uq + rng.normal(0, noise_px, uq.shape), rng.uniform(0, 512, (n_out, 2))])
    um = np.vstack([um + rng.normal(0, noise_px, um.shape), rng.uniform(0, 512, (n_out, 2))])
    # descriptors make mutual matching pair point i with point i (outliers pair wrong positions)
    desc = rng.normal(size=(len(uq), 64)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    perm = rng.permutation(len(um))
    ones = np.ones(len(uq), np.float32)
    query = Features(uq.astype(np.float32), desc, ones, (512, 512))
    match = Features(um[perm].astype(np.float32), desc[perm], ones, (512, 512))
    return query, match, len(uq) - n_out, n_out


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.parametrize("method", ["magsac", "ransac"])
@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_known_pose_with_outliers(method, seed):
    query, match, n_in, n_out = _scene(seed)
    v = verify_pair(query, match, K, None, "cosine", VerificationConfig(method=method))
    assert v.accepted, v.reason
    assert v.reason == ""
    assert v.matches == n_in + n_out
    assert v.inliers >= 0.97 * n_in
    assert v.inlier_ratio == pytest.approx(v.inliers / v.matches)
    assert 0.65 < v.inlier_ratio < 0.8
    T = v.T_query_match
    assert T is not None and T.shape == (4, 4)
    assert rotation_error_deg(R_TRUE, T[:3, :3]) < 1.0
    assert _angle_deg(T[:3, 3], T_TRUE) < 3.0
    assert np.linalg.norm(T[:3, 3]) == pytest.approx(1.0)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])


def test_many_inliers_pose_from_a_spread_subset_equals_the_full_cheirality_test(monkeypatch):
    from loopgnn_ros.core import verify

    query, match, n_in, _ = _scene(5, n=3000, outlier_fraction=0.2)
    assert n_in > 2 * verify._MAX_POSE_POINTS
    fast = verify_pair(query, match, K, None, "cosine")
    monkeypatch.setattr(verify, "_MAX_POSE_POINTS", 10**6)
    full = verify_pair(query, match, K, None, "cosine")
    assert fast.accepted and full.accepted
    assert fast.inliers == full.inliers
    np.testing.assert_allclose(fast.T_query_match, full.T_query_match, atol=1e-9)
    assert rotation_error_deg(R_TRUE, fast.T_query_match[:3, :3]) < 1.0
    assert _angle_deg(fast.T_query_match[:3, 3], T_TRUE) < 3.0


@pytest.mark.parametrize("seed", [6, 7, 8])
def test_default_iteration_cap_still_finds_a_half_outlier_model(seed):
    """At 45 % outliers (just above the accepting ratio) the default cap still finds the model."""
    query, match, n_in, _ = _scene(seed, outlier_fraction=0.45)
    v = verify_pair(query, match, K, None, "cosine", VerificationConfig(method="ransac"))
    assert v.accepted, v.reason
    assert v.inliers >= 0.97 * n_in


def test_different_intrinsics_per_camera():
    k_match = np.array([[300.0, 0.0, 250.0], [0.0, 310.0, 260.0], [0.0, 0.0, 1.0]])
    query, match, _, _ = _scene(3, k_match=k_match)
    v = verify_pair(query, match, K, k_match, "cosine")
    assert v.accepted, v.reason
    assert rotation_error_deg(R_TRUE, v.T_query_match[:3, :3]) < 1.0
    assert _angle_deg(v.T_query_match[:3, 3], T_TRUE) < 3.0


def test_low_inlier_ratio_rejected_but_scored():
    query, match, _, _ = _scene(4, outlier_fraction=0.7)
    v = verify_pair(query, match, K, None, "cosine")
    assert not v.accepted
    assert "inlier ratio" in v.reason
    assert 0.2 < v.inlier_ratio < 0.5
    assert v.T_query_match is None


def test_degenerate_inputs_are_rejected_not_raised():
    empty = Features(
        np.zeros((0, 2), np.float32), np.zeros((0, 64), np.float32), np.zeros(0, np.float32), (512, 512)
    )
    query, match, _, _ = _scene(5)
    for a, b in [(empty, empty), (empty, match), (query, empty)]:
        v = verify_pair(a, b, K, None, "cosine")
        assert not v.accepted and "too few matches" in v.reason and v.matches == 0
    few = Features(query.keypoints[:10], query.descriptors[:10], query.scores[:10], (512, 512))
    assert "too few matches" in verify_pair(few, few, K, None, "cosine").reason
    # all keypoints at one spot: no fundamental matrix
    rng = np.random.default_rng(0)
    n = 50
    desc = rng.normal(size=(n, 64)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    same = Features(np.full((n, 2), 100.0, np.float32), desc, np.ones(n, np.float32), (512, 512))
    v = verify_pair(same, same, K, None, "cosine")
    assert not v.accepted and v.reason and v.T_query_match is None


def test_mutual_matches_cosine_threshold_and_mutuality():
    a = np.eye(4, 8, dtype=np.float32)
    b = np.eye(4, 8, dtype=np.float32)[[2, 0, 3, 1]]
    b[3] = (a[1] + a[2]) / np.sqrt(2)  # cos 0.71 to a[1] and a[2]: below 0.82
    got = mutual_matches(a, b, "cosine", VerificationConfig())
    assert sorted(map(tuple, got.tolist())) == [(0, 1), (2, 0), (3, 2)]
    # one descriptor of b best for two of a: only the mutual one survives
    c = np.array([[1.0, 0.0], [0.95, 0.31]], np.float32)
    d = np.array([[1.0, 0.0]], np.float32)
    assert mutual_matches(c, d, "cosine").tolist() == [[0, 0]]
    # exact tie: two identical rows, one column: the first row wins, as argmax would
    assert mutual_matches(np.vstack([d, d]), d, "cosine").tolist() == [[0, 0]]


def test_mutual_matches_euclidean_ratio_and_hamming():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 128)).astype(np.float32)
    b = a[::-1] + 0.01 * rng.normal(size=a.shape).astype(np.float32)
    got = mutual_matches(a, b, "euclidean", VerificationConfig(ratio_threshold=0.8))
    assert sorted(map(tuple, got.tolist())) == [(i, 19 - i) for i in range(20)]
    u = 0.1 * rng.normal(size=(1, 128)).astype(np.float32)
    amb = np.vstack([a[:1] + u, a[:1] - 1.05 * u])  # two almost equally near candidates
    assert len(mutual_matches(a[:1], amb, "euclidean", VerificationConfig(ratio_threshold=0.8))) == 0
    assert mutual_matches(a[:1], amb, "euclidean").tolist() == [[0, 0]]  # ratio test off
    bits = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    flipped = bits.copy()
    flipped[:, 0] ^= 0b111  # Hamming distance 3
    got = mutual_matches(bits, flipped, "hamming", VerificationConfig(hamming_threshold=2))
    assert len(got) == 0
    got = mutual_matches(bits, flipped, "hamming", VerificationConfig(hamming_threshold=3))
    assert sorted(map(tuple, got.tolist())) == [(i, i) for i in range(30)]
    with pytest.raises(ValueError, match="metric"):
        mutual_matches(a, b, "manhattan")


def _shuffled(features, seed):
    """The same features with distinct random scores, in a random order."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(features))
    scores = rng.permutation(len(features)).astype(np.float32)
    return Features(features.keypoints[perm], features.descriptors[perm], scores, features.image_size)


def test_top_keypoints_keeps_the_highest_scores_best_first():
    query, _, _, _ = _scene(0)
    shuffled = _shuffled(query, 1)
    top = top_keypoints(shuffled, 100)
    assert len(top) == 100
    np.testing.assert_array_equal(top.scores, np.sort(shuffled.scores)[::-1][:100])
    rows = {tuple(np.r_[k, d]) for k, d in zip(shuffled.keypoints, shuffled.descriptors, strict=True)}
    assert all(tuple(np.r_[k, d]) in rows for k, d in zip(top.keypoints, top.descriptors, strict=True))
    # a row keeps its keypoint, descriptor and score together
    where = {float(s): i for i, s in enumerate(shuffled.scores)}
    for k, d, s in zip(top.keypoints, top.descriptors, top.scores, strict=True):
        np.testing.assert_array_equal(shuffled.keypoints[where[float(s)]], k)
        np.testing.assert_array_equal(shuffled.descriptors[where[float(s)]], d)
    # sorted input (XFeat's order) takes the first k; 0 or more than there are keeps all
    np.testing.assert_array_equal(top_keypoints(top, 10).keypoints, top.keypoints[:10])
    assert top_keypoints(shuffled, 0) is shuffled and top_keypoints(shuffled, 10**6) is shuffled


def _reference_mutual(a, b, threshold):
    """Mutual best cosine matches from the whole score matrix (the matcher before blocking)."""
    s = a @ b.T
    best = s.argmax(axis=1)
    rows = np.arange(len(a))
    ia = rows[(s[rows, best] >= s.max(axis=0)[best]) & (s[rows, best] > threshold)]
    jb, first = np.unique(best[ia], return_index=True)
    return sorted(zip(ia[first].tolist(), jb.tolist(), strict=True))


@pytest.mark.parametrize("block_bytes", [64, 1 << 22])
def test_blocked_and_stacked_matching_equals_the_whole_matrix(monkeypatch, block_bytes):
    from loopgnn_ros.core import verify

    monkeypatch.setattr(verify, "_BLOCK_BYTES", block_bytes)  # 64 bytes: blocks of 8 query rows
    rng = np.random.default_rng(3)
    base = rng.normal(size=(300, 16)).astype(np.float32)
    query = base + 0.3 * rng.normal(size=base.shape).astype(np.float32)
    cands = [
        base[rng.permutation(300)] + 0.3 * rng.normal(size=base.shape).astype(np.float32) for _ in range(3)
    ]
    cands.append(base[:120])  # another length: a group of its own
    unit = [c / np.linalg.norm(c, axis=1, keepdims=True) for c in [query, *cands]]
    got = verify._matches_many(query, cands, "cosine", VerificationConfig(cosine_threshold=0.5))
    for c, found in zip(unit[1:], got, strict=True):
        want = _reference_mutual(unit[0], c, 0.5)
        assert len(want) > 20
        assert sorted(map(tuple, found.tolist())) == want
        assert (
            sorted(
                map(
                    tuple,
                    mutual_matches(query, c, "cosine", VerificationConfig(cosine_threshold=0.5)).tolist(),
                )
            )
            == want
        )


def _assert_same(a, b):
    assert (a.accepted, a.inliers, a.matches, a.reason) == (b.accepted, b.inliers, b.matches, b.reason)
    assert a.inlier_ratio == b.inlier_ratio
    if a.T_query_match is None:
        assert b.T_query_match is None
    else:
        np.testing.assert_allclose(a.T_query_match, b.T_query_match, atol=1e-12)


@pytest.mark.parametrize("config", [VerificationConfig(), VerificationConfig(max_keypoints=300)])
def test_verify_many_gives_each_pair_the_outcome_of_verify_pair(config):
    query, match, _, _ = _scene(0)
    _, other, _, _ = _scene(1)  # another scene: a false candidate
    _, hard, _, _ = _scene(0, outlier_fraction=0.7)
    empty = Features(
        np.zeros((0, 2), np.float32), np.zeros((0, 64), np.float32), np.zeros(0, np.float32), (512, 512)
    )
    query = _shuffled(query, 2)  # scores in no order: the top keypoints are picked, not sliced
    candidates = [_shuffled(match, 3), other, empty, hard, match]
    single = [verify_pair(query, c, K, None, "cosine", config) for c in candidates]
    assert single[0].accepted and single[-1].accepted and not single[1].accepted and not single[2].accepted
    for v, s in zip(verify_many(query, candidates, K, None, "cosine", config), single, strict=True):
        _assert_same(v, s)
    with ThreadPoolExecutor(2) as pool:
        threaded = verify_many(query, candidates, K, None, "cosine", config, map_fn=pool.map)
    for v, s in zip(threaded, single, strict=True):
        _assert_same(v, s)


def test_a_pool_runs_each_pairs_matching_too(monkeypatch):
    """The descriptor product is most of a pair's cost: it runs on the pool's threads, not before them."""
    from loopgnn_ros.core import verify

    query, match, _, _ = _scene(0)
    _, other, _, _ = _scene(1)
    threads: list[int] = []
    cosine_mutual = verify._cosine_mutual

    def recorded(*args, **kwargs):
        threads.append(threading.get_ident())
        return cosine_mutual(*args, **kwargs)

    monkeypatch.setattr(verify, "_cosine_mutual", recorded)
    with ThreadPoolExecutor(2, thread_name_prefix="verify-test") as pool:
        outcomes = verify_many(
            query, [match, other, match], K, None, "cosine", VerificationConfig(), pool.map
        )
    assert [o.accepted for o in outcomes] == [True, False, True]
    assert len(threads) == 3 and threading.get_ident() not in threads


def test_ratio_iterations_follow_the_accepting_ratio():
    assert estimator_iterations(VerificationConfig(ratio_iterations=False)) == 2000
    capped = VerificationConfig()
    assert capped.ratio_iterations
    assert estimator_iterations(capped) == 881  # log(0.001) / log(1 - 0.5^7)
    assert estimator_iterations(replace(capped, min_inlier_ratio=0.3)) == 2000  # max_iterations still caps
    assert estimator_iterations(replace(capped, min_inlier_ratio=1.0)) == 1
    assert estimator_iterations(replace(capped, min_inlier_ratio=0.0)) == 2000


@pytest.mark.parametrize("method", ["magsac", "ransac"])
@pytest.mark.parametrize("outliers", [0.2, 0.4, 0.45, 0.7])
def test_ratio_iterations_reject_no_pair_the_full_cap_accepts(method, outliers):
    """Down to 55 % inliers (just above the accepting 50 %), the capped estimator accepts what 2000
    iterations accept, with the same model; a hopeless pair is rejected by both."""
    for seed in range(4):
        query, match, n_in, _ = _scene(10 + seed, outlier_fraction=outliers)
        full = verify_pair(
            query, match, K, None, "cosine", VerificationConfig(method, ratio_iterations=False)
        )
        fast = verify_pair(
            query, match, K, None, "cosine", VerificationConfig(method=method, ratio_iterations=True)
        )
        assert fast.accepted == full.accepted == (outliers < 0.5), (fast.reason, full.reason)
        if full.accepted:
            assert fast.inliers >= 0.97 * n_in and abs(fast.inliers - full.inliers) <= 0.02 * n_in
            assert rotation_error_deg(full.T_query_match[:3, :3], fast.T_query_match[:3, :3]) < 0.5
