"""Tests of the shared SQLite layer; both stores refuse files they do not own without touching them."""

from __future__ import annotations

import hashlib
import sqlite3
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from loopgnn_ros.core.posegraph import PoseGraphStore, PoseGraphStoreError
from loopgnn_ros.core.sqlite import (
    ARRAY_DTYPES,
    BlobError,
    connect,
    decode_array,
    enable_wal,
    encode_array,
    float64_array,
    float64_blob,
    integrity_problem,
    read_version,
    table_names,
    version_text,
)
from loopgnn_ros.core.store import MapMetadata, MapStore, MapStoreError
from loopgnn_ros.core.types import Keyframe


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _journal_mode(path: Path) -> str:
    with closing(sqlite3.connect(path)) as conn:
        return str(conn.execute("PRAGMA journal_mode").fetchone()[0])


def test_versions_are_integers_stored_as_decimal_text() -> None:
    assert version_text(1) == "1" and read_version("1") == 1 and read_version("12") == 12
    for bad in (None, "", "01", " 1", "1.0", "one", "١", 1):
        assert read_version(bad) is None, bad


@pytest.mark.parametrize("dtype", sorted(ARRAY_DTYPES))
def test_typed_arrays_round_trip(dtype: str) -> None:
    array = (np.arange(24).reshape(2, 3, 4) % 7).astype(dtype)
    data, name, shape = encode_array(array)
    assert (name, shape) == (dtype, "2,3,4") and len(data) == array.nbytes
    back = decode_array(data, name, shape)
    assert back.dtype == array.dtype and back.flags.writeable
    np.testing.assert_array_equal(back, array)


def test_typed_arrays_refuse_objects_and_corrupt_blobs() -> None:
    with pytest.raises(ValueError, match="dtype object"):
        encode_array(np.array([object()], dtype=object))
    data, name, shape = encode_array(np.ones((2, 3), np.float32))
    with pytest.raises(BlobError, match="unsupported dtype 'object'"):
        decode_array(data, "object", shape)
    with pytest.raises(BlobError, match=r"5 values where shape \(2, 3\)"):
        decode_array(data[:20], name, shape)
    with pytest.raises(BlobError, match="values where shape"):
        decode_array(data[:-1], name, shape)  # not a whole number of values
    with pytest.raises(BlobError, match="shape 'a,b'"):
        decode_array(data, name, "a,b")


def test_float64_blobs_are_little_endian_and_size_checked() -> None:
    pose = np.arange(16, dtype=np.float64).reshape(4, 4)
    blob = float64_blob(pose, (4, 4))
    assert blob == pose.astype("<f8").tobytes()
    back = float64_array(blob, (4, 4))
    assert back is not None and back.dtype == np.float64 and back.flags.writeable
    np.testing.assert_array_equal(back, pose)
    assert float64_array(blob[:-8], (4, 4)) is None
    assert float64_array("text", (4, 4)) is None


def test_connect_creates_the_folder_and_reports_tables(tmp_path: Path) -> None:
    path = tmp_path / "new" / "dir" / "x.db"
    conn = connect(path)
    assert table_names(conn) == set() and integrity_problem(conn) is None
    enable_wal(conn)
    conn.execute("CREATE TABLE t (a INTEGER)")
    assert table_names(conn) == {"t"}
    conn.close()
    assert _journal_mode(path) == "wal"
    memory = connect(None)
    assert table_names(memory) == set()
    memory.close()


def _foreign(path: Path) -> Path:
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE songs (title TEXT)")
        conn.execute("INSERT INTO songs VALUES (?)", ("la",))
    conn.close()
    return path


def test_pose_graph_store_refuses_foreign_and_other_version_files_untouched(tmp_path: Path) -> None:
    foreign = _foreign(tmp_path / "foreign.db")
    before = _sha(foreign)
    with pytest.raises(PoseGraphStoreError, match="another kind"):
        PoseGraphStore(foreign)
    assert _sha(foreign) == before and _journal_mode(foreign) == "delete"

    other = tmp_path / "other.db"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        conn.executemany(
            "INSERT INTO meta VALUES (?, ?)", [("format", "loopgnn_posegraph"), ("version", "2")]
        )
    conn.close()
    before = _sha(other)
    with pytest.raises(PoseGraphStoreError, match="version '2', expected 'loopgnn_posegraph' version '1'"):
        PoseGraphStore(other)
    assert _sha(other) == before
    with sqlite3.connect(other) as conn:  # no tables were added to it
        assert table_names(conn) == {"meta"}
    conn.close()


def test_pose_graph_store_writes_and_reads_version_text_one(tmp_path: Path) -> None:
    path = tmp_path / "graph.db"
    store = PoseGraphStore(path)
    store.append_keyframe(Keyframe(id=0, stamp_ns=5))
    store.close()
    with sqlite3.connect(path) as conn:
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    conn.close()
    assert meta == {"format": "loopgnn_posegraph", "version": "1"}  # the format files have always had
    assert _journal_mode(path) == "wal"
    again = PoseGraphStore(path)
    assert [r.id for r in again.records() if isinstance(r, Keyframe)] == [0]
    again.close()


def test_map_store_refuses_another_schema_version_untouched(tmp_path: Path) -> None:
    path = tmp_path / "map.db"
    MapStore(path, MapMetadata("xfeat", "abc")).close()
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE metadata SET value = '2' WHERE key = 'schema_version'")
    conn.execute("PRAGMA journal_mode=DELETE")  # outside the transaction, so that it takes
    conn.close()
    assert _journal_mode(path) == "delete"
    before = _sha(path)
    with pytest.raises(MapStoreError, match="schema version 2, this build reads 1"):
        MapStore(path, MapMetadata("xfeat", "abc"))
    assert _sha(path) == before and _journal_mode(path) == "delete"


def test_the_map_log_is_checkpointed_by_its_own_thread_and_nothing_is_lost(tmp_path: Path) -> None:
    import threading
    import time

    from loopgnn_ros.core.types import Features

    path = tmp_path / "map.db"
    rng = np.random.default_rng(0)
    store = MapStore(path)
    assert store._conn.execute("PRAGMA wal_autocheckpoint").fetchone()[0] == 0  # no commit checkpoints
    checkpointer = store._checkpointer
    assert checkpointer is not None and checkpointer._thread.is_alive()
    for i in range(12):  # ~0.6 MB each: beyond SQLite's 1000-page automatic checkpoint
        desc = rng.standard_normal((2048, 64)).astype(np.float32)
        feats = Features(
            rng.uniform(0, 512, (2048, 2)).astype(np.float32), desc, np.ones(2048, np.float32), (512, 512)
        )
        store.add(Keyframe(i, i * 10**8), feats, rng.standard_normal(64).astype(np.float32))
    deadline = time.monotonic() + 10.0
    while checkpointer.checkpoints == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert checkpointer.checkpoints >= 1 and checkpointer.failures == 0
    time.sleep(2 * checkpointer.period_s)  # the last poke's checkpoint
    with closing(sqlite3.connect(str(path))) as other:  # a passive checkpoint now finds nothing left to copy
        busy, log, copied = other.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
    assert busy == 0 and log == copied
    store.close()
    assert not checkpointer._thread.is_alive()
    assert checkpointer._thread not in threading.enumerate()  # (other tests' open stores keep theirs)
    assert not Path(f"{path}-wal").exists() or Path(f"{path}-wal").stat().st_size == 0  # truncated on close
    with MapStore(path) as again:
        assert len(again) == 12
        np.testing.assert_array_equal(again.features(11).descriptors, desc)
