import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopgnn_ros.core.geometry import rotation_error_deg
from loopgnn_ros.core.types import Features
from loopgnn_ros.core.verify import VerificationConfig, mutual_matches, verify_pair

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
