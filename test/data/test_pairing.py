import numpy as np

from loopgnn_ros.data.pairing import PairerStats, nearest_indices, pair_stream

MS = 1_000_000


def test_nearest_indices_known_answer() -> None:
    pivot = np.array([0, 100, 200, 300]) * MS
    other = np.array([3, 48, 152, 290, 340]) * MS
    idx = nearest_indices(pivot, other, 20 * MS)
    assert idx.tolist() == [0, -1, -1, 3]
    idx = nearest_indices(pivot, other, 60 * MS)
    assert idx.tolist() == [0, 1, 2, 3]
    assert nearest_indices(pivot, [], MS).tolist() == [-1] * 4


def test_pair_stream_matches_nearest_indices() -> None:
    rng = np.random.default_rng(0)
    images = np.cumsum(rng.integers(90, 110, 100)) * MS
    odom = np.cumsum(rng.integers(40, 60, 220)) * MS
    msgs = sorted(
        [("image", int(t), i) for i, t in enumerate(images)]
        + [("odom", int(t), j) for j, t in enumerate(odom)]
        + [("other", int(t), -1) for t in images + 1],
        key=lambda m: m[1],
    )
    stats = PairerStats()
    matches = list(pair_stream(msgs, ["image", "odom"], tolerance_ns=10 * MS, stats=stats))
    idx = nearest_indices(images, odom, 10 * MS)
    assert {m.items["image"]: m.items["odom"] for m in matches} == {
        i: int(j) for i, j in enumerate(idx) if j >= 0
    }
    assert stats.matched == len(matches)
    assert stats.unmatched == int(np.sum(idx < 0))
