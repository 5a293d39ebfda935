import dataclasses
import hashlib

import numpy as np

from loopgnn_ros.core.verify import VerificationConfig
from loopgnn_ros.learn.methods.scores import Verified
from loopgnn_ros.learn.methods.verification_cache import NEUTRAL_FIELDS, VerificationCache, verification_key

STAMPS = np.arange(5, dtype=np.int64) * 10**8
K = np.array([[400.0, 0.0, 256.0], [0.0, 400.0, 256.0], [0.0, 0.0, 1.0]])


def _key(config):
    return verification_key(STAMPS, "xfeat", 2048, K, config)


def test_key_changes_with_every_verification_setting():
    base = VerificationConfig()
    changed = [
        dataclasses.replace(base, max_keypoints=1024),
        dataclasses.replace(base, max_keypoints=768),
        dataclasses.replace(base, ratio_iterations=not base.ratio_iterations),
        dataclasses.replace(base, max_keypoints=1024, ratio_iterations=False),
        dataclasses.replace(base, min_inlier_ratio=0.6),
        dataclasses.replace(base, max_iterations=1000),
    ]
    keys = [_key(c) for c in [base, *changed]]
    assert len(set(keys)) == len(keys)
    assert _key(dataclasses.replace(base, max_keypoints=1024)) == _key(VerificationConfig(max_keypoints=1024))


def test_key_of_the_neutral_new_fields_is_the_key_before_they_existed():
    """Outcomes cached before max_keypoints / ratio_iterations existed are still found (same verification)."""
    config = VerificationConfig(ratio_iterations=False)
    old_fields = {k: v for k, v in dataclasses.asdict(config).items() if k not in NEUTRAL_FIELDS}
    digest = hashlib.sha1(STAMPS.tobytes())
    digest.update(f"xfeat|2048|{sorted(old_fields.items())}".encode())
    digest.update(K.tobytes())
    assert _key(config) == digest.hexdigest()[:12]
    assert all(getattr(config, name) == value for name, value in NEUTRAL_FIELDS.items())


def test_outcomes_round_trip_through_the_file(tmp_path):
    path = tmp_path / f"verify_xfeat_{_key(VerificationConfig(max_keypoints=1024))}.npz"
    cache = VerificationCache(path)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]
    cache.put((3, 1), Verified(True, 0.75, T, 90))
    cache.put((4, 0), Verified(False, 0.2, None, 12))
    cache.save()
    loaded = VerificationCache(path)
    assert len(loaded) == 2
    got = loaded.get((3, 1))
    assert got is not None and got.accepted and got.inlier_ratio == 0.75 and got.inliers == 90
    np.testing.assert_array_equal(got.T_query_match, T)
    miss = loaded.get((4, 0))
    assert miss is not None and not miss.accepted and miss.T_query_match is None
