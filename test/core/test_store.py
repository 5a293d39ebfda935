"""Tests of the SQLite map store: round trips, reopen, corrupt and foreign files."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.store import MapMetadata, MapStore, MapStoreError
from loopgnn_ros.core.types import Features, Keyframe, LoopClosure

META = MapMetadata(extractor="xfeat", vocabulary_sha="abc123", descriptor_dim=64)


def _features(rng: np.random.Generator, n: int, binary: bool = False) -> Features:
    desc = rng.integers(0, 255, (n, 32), dtype=np.uint8) if binary else rng.random((n, 64), dtype=np.float32)
    return Features(
        keypoints=rng.random((n, 2), dtype=np.float32) * 512,
        descriptors=desc,
        scores=rng.random(n, dtype=np.float32),
        image_size=(512, 384),
    )


def _keyframe(i: int) -> Keyframe:
    cov = np.diag(np.arange(1, 7, dtype=np.float64)) * (i + 1)
    return Keyframe(
        i, 1_000_000_000 * (i + 1), make_pose([i, 2.0 * i, 0.5], [0, 0, np.sin(i / 4), np.cos(i / 4)]), cov
    )


def _fill(store: MapStore, n: int, rng: np.random.Generator) -> list[Features]:
    feats = []
    for i in range(n):
        f = _features(rng, 10 + i)
        store.add(_keyframe(i), f, rng.random(128, dtype=np.float32), rng.random(16, dtype=np.float32))
        feats.append(f)
    return feats


def _closure() -> LoopClosure:
    return LoopClosure(
        query_id=3,
        match_id=1,
        query_stamp_ns=4_000_000_000,
        match_stamp_ns=2_000_000_000,
        T_query_match=make_pose([0.0, 0.6, 0.8], [0, 0.1, 0, 0.995]),
        covariance=np.eye(6) * 0.01,
        score=0.9,
        inlier_ratio=0.7,
        inliers=123,
    )


def test_round_trip_in_memory() -> None:
    rng = np.random.default_rng(0)
    store = MapStore(None, META, cache_size=2)
    feats = _fill(store, 4, rng)
    store.add_closure(_closure())
    assert len(store) == 4
    assert store.next_id() == 4
    for i, f in enumerate(feats):
        got = store.features(i)
        np.testing.assert_array_equal(got.keypoints, f.keypoints)
        np.testing.assert_array_equal(got.descriptors, f.descriptors)
        np.testing.assert_array_equal(got.scores, f.scores)
        assert got.image_size == (512, 384)
        kf = store.keyframe(i)
        np.testing.assert_array_equal(kf.pose, _keyframe(i).pose)
        np.testing.assert_array_equal(kf.covariance, _keyframe(i).covariance)
    (closure,) = store.closures()
    np.testing.assert_allclose(closure.T_query_match, _closure().T_query_match)
    assert (closure.query_id, closure.match_id, closure.inliers) == (3, 1, 123)
    assert closure.metric_scale is False
    with pytest.raises(KeyError):
        store.features(99)


def test_ids_must_increase() -> None:
    rng = np.random.default_rng(1)
    store = MapStore(None, META)
    _fill(store, 2, rng)
    with pytest.raises(ValueError, match="greater than"):
        store.add(_keyframe(1), _features(rng, 5), np.zeros(128, np.float32))


def test_reopen_continues(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = tmp_path / "maps" / "map.db"
    store = MapStore(path, META)
    feats = _fill(store, 3, rng)
    binary = _features(rng, 7, binary=True)
    store.add(_keyframe(3), binary, np.ones(128, np.float32))
    store.add_closure(_closure())
    store.close()
    assert store_mode(path) == "wal"

    again = MapStore(path, META, cache_size=0)
    assert len(again) == 4 and again.next_id() == 4
    np.testing.assert_array_equal(again.features(1).descriptors, feats[1].descriptors)
    got = again.features(3).descriptors
    assert got.dtype == np.uint8 and got.shape == (7, 32)
    np.testing.assert_array_equal(got, binary.descriptors)
    vlads = list(again.vlad_descriptors())
    assert [v[0] for v in vlads] == [0, 1, 2, 3] and vlads[3][2].shape == (128,)
    assert [e[0] for e in again.embeddings()] == [0, 1, 2]
    assert len(again.closures()) == 1
    again.add(_keyframe(4), feats[0], np.zeros(128, np.float32))
    assert again.next_id() == 5
    again.close()


def store_mode(path: Path) -> str:
    with sqlite3.connect(path) as conn:
        return str(conn.execute("PRAGMA journal_mode").fetchone()[0])


def test_metadata_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    store = MapStore(path, META)
    _fill(store, 1, np.random.default_rng(3))
    store.close()
    with pytest.raises(MapStoreError, match="vocabulary_sha"):
        MapStore(path, MapMetadata("xfeat", "other", 64))
    with pytest.raises(MapStoreError, match="extractor"):
        MapStore(path, MapMetadata("orb", "abc123", 64))
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE metadata SET value = '999' WHERE key = 'schema_version'")
    with pytest.raises(MapStoreError, match="schema version"):
        MapStore(path, META)


def test_corrupt_file_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    garbage = b"this is not a database at all" * 100
    path.write_bytes(garbage)
    with pytest.raises(MapStoreError, match="not a readable SQLite"):
        MapStore(path, META)
    assert path.read_bytes() == garbage


def test_foreign_sqlite_file(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE people (name TEXT)")
    with pytest.raises(MapStoreError, match="not a loopgnn map"):
        MapStore(path, META)


def test_empty_map_adopts_metadata() -> None:
    store = MapStore(None)
    store.check_metadata(META)
    assert store.metadata()["vocabulary_sha"] == "abc123"


def test_half_precision_descriptors_halve_the_map_and_read_back_as_float32(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    dense = [_features(rng, 2000) for _ in range(3)]
    sizes = {}
    for dtype in ("float32", "float16"):
        path = tmp_path / f"{dtype}.db"
        store = MapStore(path, META, cache_size=0, descriptor_dtype=dtype)
        for i, f in enumerate(dense):
            store.add(_keyframe(i), f, rng.random(128, dtype=np.float32))
        store.close()
        sizes[dtype] = path.stat().st_size
        # reopened by a store of the other precision: rows keep the precision they were written with
        other = MapStore(path, META, descriptor_dtype="float32" if dtype == "float16" else "float16")
        for i, f in enumerate(dense):
            got = other.features(i)
            assert got.descriptors.dtype == np.float32
            tol = 0.0 if dtype == "float32" else 5e-4
            np.testing.assert_allclose(got.descriptors, f.descriptors, rtol=tol, atol=1e-7)
            np.testing.assert_array_equal(got.keypoints, f.keypoints)
        other.close()
    # descriptors are 2000 x 64 x 4 bytes of the 2000 x (2 + 64 + 1) x 4 per keyframe
    assert sizes["float16"] < 0.62 * sizes["float32"]


def test_half_precision_leaves_binary_descriptors_alone() -> None:
    rng = np.random.default_rng(4)
    store = MapStore(None, META, descriptor_dtype="float16")
    f = _features(rng, 50, binary=True)
    store.add(_keyframe(0), f, rng.random(128, dtype=np.float32))
    got = store.features(0)
    assert got.descriptors.dtype == np.uint8
    np.testing.assert_array_equal(got.descriptors, f.descriptors)
    with pytest.raises(ValueError, match="descriptor_dtype"):
        MapStore(None, META, descriptor_dtype="int8")
