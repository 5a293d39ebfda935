"""Persistent keyframe map in SQLite: keyframes, local features, VLAD descriptors, embeddings, closures.

Arrays are stored as raw bytes next to their dtype and shape (no pickle, see :mod:`loopgnn_ros.core.sqlite`);
every statement uses bound parameters. Local features stay on disk and are read back only for verification,
through a small LRU cache. A file map runs in WAL mode; an empty path keeps the map in memory. A file that is
not a loopgnn map of this schema is refused before anything is written to it, and so is a file another
process holds open (``<map>.lock``) or one on a read-only or nearly full file system. If the disk fills up
while the map is in use, the failed write is rolled back, logged once and counted, and that keyframe and
every later one are kept in memory (:mod:`loopgnn_ros.core.store_overflow`): detection goes on, the file
keeps everything written before, and the keyframes held in memory are lost on restart.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.map_schema import (
    DESCRIPTOR_DTYPES,
    SCHEMA,
    SCHEMA_VERSION,
    MapMetadata,
    MapStoreError,
    closure_from_row,
    decode_blob,
    features_from_row,
    matrix_from_blob,
)
from loopgnn_ros.core.sqlite import (
    StorageError,
    WalCheckpointer,
    commit_and_truncate_log,
    connect,
    enable_wal,
    encode_array,
    float64_blob,
    integrity_problem,
    is_disk_full,
    is_storage_fault,
    lock_file,
    read_version,
    table_names,
    version_text,
)
from loopgnn_ros.core.store_overflow import MemoryOverflow
from loopgnn_ros.core.store_vocabulary import VocabularyRows
from loopgnn_ros.core.types import Features, Keyframe, LoopClosure

__all__ = ["DESCRIPTOR_DTYPES", "SCHEMA_VERSION", "MapMetadata", "MapStore", "MapStoreError"]

_LOG = logging.getLogger(__name__)


class MapStore(VocabularyRows):
    """SQLite map of keyframes, their features, global descriptors, embeddings and loop closures.

    Args:
        path: SQLite file; None or empty keeps the map in memory. An existing file is reopened and
            checked (schema version, extractor, vocabulary); a missing one is created.
        metadata: what the map is built with; None skips the check on reopen (read-only inspection).
        cache_size: number of keyframes whose local features are kept in RAM (LRU).
        descriptor_dtype: how float local descriptors are written: ``float32`` (exact) or ``float16``
            (half the disk, or RAM for an in-memory map; a relative rounding of 5e-4, read back as
            float32). Binary (uint8) descriptors are stored as they are. An existing map keeps the
            precision its rows were written with.
        min_free_bytes: refuse to open a file on a file system with less free space than this.
        max_keypoints: a stored entry claiming more keypoints than this (> 0) is refused as corrupt before
            its arrays are allocated.

    Attributes:
        write_failures: writes refused by a full disk (the first one is logged).

    Raises:
        MapStoreError: if the file is not a loopgnn map, is corrupt, was built with another schema,
            extractor or vocabulary, is in use by another process, or its file system is read-only or full.
    """

    def __init__(
        self,
        path: Path | str | None = None,
        metadata: MapMetadata | None = None,
        *,
        cache_size: int = 16,
        descriptor_dtype: str = "float32",
        min_free_bytes: int = 0,
        max_keypoints: int = 0,
    ) -> None:
        if descriptor_dtype not in DESCRIPTOR_DTYPES:
            raise ValueError(
                f"unknown descriptor_dtype {descriptor_dtype!r}: choose {' or '.join(DESCRIPTOR_DTYPES)}"
            )
        self.descriptor_dtype = descriptor_dtype
        self.max_keypoints = int(max_keypoints)
        self.path = Path(path) if path else None
        self._cache: OrderedDict[int, Features] = OrderedDict()
        self._cache_size = max(0, int(cache_size))
        self._lock = threading.RLock()
        self.overflow: MemoryOverflow | None = None
        self.write_failures = 0
        self._file_lock = None
        self._checkpointer: WalCheckpointer | None = None
        if self.path is not None:
            try:
                self._file_lock = lock_file(self.path, min_free_bytes=min_free_bytes)
            except StorageError as exc:
                raise MapStoreError(f"cannot open the map: {exc}") from None
        existed = self.path is not None and self.path.exists() and self.path.stat().st_size > 0
        try:
            self._conn = connect(self.path, check_same_thread=False)
            self._open(existed, metadata)
        except (sqlite3.OperationalError, OSError) as exc:
            if not is_storage_fault(exc):
                raise self._refused(exc) from exc
            self._release()
            raise MapStoreError(
                f"cannot write the map {self.path} ({exc}): its file system is read-only or full; "
                "point map_path at a writable file system with free space"
            ) from exc
        except sqlite3.DatabaseError as exc:
            raise self._refused(exc) from exc
        except MapStoreError:
            self._release()
            raise

    def _release(self) -> None:
        """Stop the log's checkpoints, close the connection (if open) and drop the file lock."""
        if self._checkpointer is not None:
            self._checkpointer.stop()
            self._checkpointer = None
        conn = getattr(self, "_conn", None)
        if conn is not None:
            conn.close()
        if self._file_lock is not None:
            self._file_lock.close()
            self._file_lock = None

    def _refused(self, exc: BaseException) -> MapStoreError:
        self._release()
        return MapStoreError(
            f"map file {self.path} is not a readable SQLite database ({exc}): "
            "move it away or point map_path at a new file"
        )

    def _open(self, existed: bool, metadata: MapMetadata | None) -> None:
        conn = self._conn
        if existed:
            self._check_existing()
        if self.path is not None:
            enable_wal(conn)
            self._checkpointer = WalCheckpointer(self.path, conn)
        conn.executescript(SCHEMA)
        if existed:
            if metadata is not None:
                self.check_metadata(metadata)
            _LOG.info("reopened map %s with %d keyframes", self.path, len(self))
        else:
            self._write_metadata(metadata or MapMetadata(extractor="", vocabulary_sha=""))

    def _check_existing(self) -> None:
        """Refuse a corrupt, foreign or other-schema file before anything is written to it."""
        conn = self._conn
        problem = integrity_problem(conn)
        if problem is not None:
            raise MapStoreError(f"map file {self.path} failed its integrity check: {problem}")
        if "metadata" not in table_names(conn):
            raise MapStoreError(
                f"{self.path} is an SQLite file but not a loopgnn map (no metadata table): "
                "point map_path at a new file"
            )
        version = dict(conn.execute("SELECT key, value FROM metadata").fetchall()).get("schema_version")
        if read_version(version) != SCHEMA_VERSION:
            raise MapStoreError(
                f"map {self.path} has schema version {version}, this build reads {SCHEMA_VERSION}: "
                "rebuild the map (point map_path at a new file)"
            )

    def _write_metadata(self, meta: MapMetadata) -> None:
        rows = [
            ("schema_version", version_text(SCHEMA_VERSION)),
            ("extractor", meta.extractor),
            ("vocabulary_sha", meta.vocabulary_sha),
            ("descriptor_dim", str(meta.descriptor_dim)),
        ]
        with self._lock, self._conn:
            self._conn.executemany("INSERT OR REPLACE INTO metadata (key, value) VALUES (?, ?)", rows)

    def check_metadata(self, metadata: MapMetadata) -> None:
        """Check that the map was built with ``metadata``; an empty map simply adopts it.

        Raises:
            MapStoreError: if a non-empty map was built with another extractor or vocabulary.
        """
        if len(self) == 0:
            self._write_metadata(metadata)
            return
        stored = self.metadata()
        expected = {
            "extractor": metadata.extractor,
            "vocabulary_sha": metadata.vocabulary_sha,
            "descriptor_dim": str(metadata.descriptor_dim),
        }
        for key, value in expected.items():
            if stored.get(key) != value:
                raise MapStoreError(
                    f"map {self.path} was built with {key}={stored.get(key)!r} but the detector runs with "
                    f"{key}={value!r}: use the same {key} or point map_path at a new file"
                )

    # ------------------------------------------------------------------ writing
    def add(
        self,
        keyframe: Keyframe,
        features: Features,
        vlad: npt.NDArray[np.float32],
        embedding: npt.NDArray[np.float32] | None = None,
    ) -> None:
        """Store one keyframe with its features, VLAD descriptor and (optional) node embedding.

        Raises:
            ValueError: if the keyframe id is not greater than every stored id.
        """
        with self._lock:
            last = self.max_id()
            if last is not None and keyframe.id <= last:
                raise ValueError(f"keyframe id {keyframe.id} must be greater than the last stored id {last}")
            if self.overflow is None:
                try:
                    self._add(keyframe, features, vlad, embedding)
                    self._remember(int(keyframe.id), features)
                    if self._checkpointer is not None:
                        self._checkpointer.poke()
                    return
                except sqlite3.OperationalError as exc:
                    if not is_disk_full(exc):
                        raise
                    self._disk_full(exc, f"keyframe {keyframe.id}")
            assert self.overflow is not None
            self.overflow.add(keyframe, features, vlad, embedding)

    def _disk_full(self, exc: BaseException, what: str) -> None:
        """Count a write the full disk refused; from the first on, new rows are held in memory."""
        self.write_failures += 1
        if self.overflow is None:
            self.overflow = MemoryOverflow()
            _LOG.error(
                "the disk of the map %s is full (%s writing %s): the map file keeps its %d keyframes; this "
                "and later keyframes are kept in memory only and are lost on restart",
                self.path,
                exc,
                what,
                self._stored_count(),
            )

    @property
    def in_memory_keyframes(self) -> int:
        """Return how many keyframes are held in memory because the disk was full (0 normally)."""
        return 0 if self.overflow is None else len(self.overflow)

    def _add(
        self,
        keyframe: Keyframe,
        features: Features,
        vlad: npt.NDArray[np.float32],
        embedding: npt.NDArray[np.float32] | None,
    ) -> None:
        conn = self._conn
        pose = float64_blob(keyframe.pose, (4, 4))
        cov = float64_blob(keyframe.covariance, (6, 6))
        with conn:
            conn.execute(
                "INSERT INTO keyframes (id, stamp_ns, pose, covariance) VALUES (?, ?, ?, ?)",
                (int(keyframe.id), int(keyframe.stamp_ns), pose, cov),
            )
            kp, desc, sc = (
                encode_array(features.keypoints),
                encode_array(self._stored_descriptors(features.descriptors)),
                encode_array(features.scores),
            )
            conn.execute(
                "INSERT INTO features VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (int(keyframe.id), int(features.image_size[0]), int(features.image_size[1]), *kp, *desc, *sc),
            )
            conn.execute("INSERT INTO vlad VALUES (?, ?, ?, ?)", (int(keyframe.id), *encode_array(vlad)))
            if embedding is not None:
                conn.execute(
                    "INSERT INTO embeddings VALUES (?, ?, ?, ?)", (int(keyframe.id), *encode_array(embedding))
                )
            if int(keyframe.session) != self._session_before(int(keyframe.id)):
                conn.execute(
                    "INSERT INTO session_starts VALUES (?, ?)", (int(keyframe.id), int(keyframe.session))
                )

    def _session_before(self, keyframe_id: int) -> int:
        """Return the session of the last stored keyframe before ``keyframe_id`` (0 for none)."""
        row = self._conn.execute(
            "SELECT session FROM session_starts WHERE keyframe_id < ? ORDER BY keyframe_id DESC LIMIT 1",
            (keyframe_id,),
        ).fetchone()
        return 0 if row is None else int(row[0])

    def add_closure(self, closure: LoopClosure) -> None:
        """Store (or replace) one loop closure."""
        t = float64_blob(closure.T_query_match, (4, 4))
        cov = float64_blob(closure.covariance, (6, 6))
        with self._lock:
            if self.overflow is None:
                try:
                    self._add_closure(closure, t, cov)
                    return
                except sqlite3.OperationalError as exc:
                    if not is_disk_full(exc):
                        raise
                    self._disk_full(exc, f"loop closure {closure.query_id} -> {closure.match_id}")
            assert self.overflow is not None
            self.overflow.add_closure(closure)

    def _add_closure(self, closure: LoopClosure, t: bytes, cov: bytes) -> None:
        with self._conn:
            self._conn.execute(
                "INSERT OR REPLACE INTO closures VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    int(closure.query_id),
                    int(closure.match_id),
                    int(closure.query_stamp_ns),
                    int(closure.match_stamp_ns),
                    t,
                    int(bool(closure.metric_scale)),
                    cov,
                    float(closure.score),
                    float(closure.inlier_ratio),
                    int(closure.inliers),
                ),
            )

    def flush(self) -> None:
        """Commit and checkpoint the write-ahead log into the main file.

        On a full disk the checkpoint cannot grow the file: what is committed stays in the write-ahead
        log, which SQLite reads back on the next open, so nothing committed is lost.

        Raises:
            sqlite3.OperationalError: if the file system refuses the commit for another reason.
        """
        with self._lock:
            commit_and_truncate_log(self._conn, self.path, "map")

    def close(self) -> None:
        """Flush and close the database; release the file's lock."""
        with self._lock:
            try:
                self.flush()
            finally:
                self._release()

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reading
    def _all(self, sql: str, params: tuple[object, ...] = ()) -> list[Any]:
        with self._lock:
            return list(self._conn.execute(sql, params).fetchall())

    def _one(self, sql: str, params: tuple[object, ...] = ()) -> Any:
        rows = self._all(sql, params)
        return rows[0] if rows else None

    def _stored_count(self) -> int:
        return int(self._all("SELECT COUNT(*) FROM keyframes")[0][0])

    def __len__(self) -> int:
        """Return the number of keyframes in the map (those held in memory after a full disk included)."""
        return self._stored_count() + self.in_memory_keyframes

    def max_id(self) -> int | None:
        """Return the largest keyframe id in the map, or None for an empty map."""
        if self.overflow is not None and len(self.overflow):
            return self.overflow.max_id()
        row = self._all("SELECT MAX(id) FROM keyframes")[0]
        return None if row[0] is None else int(row[0])

    def next_id(self) -> int:
        """Return the id the next keyframe should get (one after the largest stored id)."""
        last = self.max_id()
        return 0 if last is None else last + 1

    def metadata(self) -> dict[str, str]:
        """Return the stored metadata (schema version, extractor, vocabulary sha, descriptor dim)."""
        return dict(self._all("SELECT key, value FROM metadata"))

    def keyframe(self, keyframe_id: int) -> Keyframe:
        """Return one stored keyframe.

        Raises:
            KeyError: if no keyframe has this id.
        """
        if self.overflow is not None and int(keyframe_id) in self.overflow.keyframes:
            return self.overflow.keyframes[int(keyframe_id)]
        row = self._one(
            "SELECT id, stamp_ns, pose, covariance FROM keyframes WHERE id = ?", (int(keyframe_id),)
        )
        if row is None:
            raise KeyError(f"no keyframe {keyframe_id} in the map")
        session = self._session_before(int(row[0]) + 1)
        return Keyframe(
            int(row[0]), int(row[1]), matrix_from_blob(row[2], 4), matrix_from_blob(row[3], 6), session
        )

    def keyframes(self) -> list[Keyframe]:
        """Return every keyframe of the map in id order."""
        rows = self._all("SELECT id, stamp_ns, pose, covariance FROM keyframes ORDER BY id")
        starts = dict(self._all("SELECT keyframe_id, session FROM session_starts"))
        out: list[Keyframe] = []
        session = 0
        for r in rows:
            session = int(starts.get(r[0], session))
            out.append(
                Keyframe(int(r[0]), int(r[1]), matrix_from_blob(r[2], 4), matrix_from_blob(r[3], 6), session)
            )
        if self.overflow is not None:
            out.extend(self.overflow.keyframes[k] for k in sorted(self.overflow.keyframes))
        return out

    def features(self, keyframe_id: int) -> Features:
        """Return the local features of one keyframe (from the LRU cache or the disk).

        Raises:
            KeyError: if no keyframe has this id.
        """
        key = int(keyframe_id)
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            return cached
        if self.overflow is not None and key in self.overflow.features:
            return self.overflow.features[key]
        row = self._one(
            "SELECT width, height, keypoints, keypoints_dtype, keypoints_shape, descriptors, "
            "descriptors_dtype, descriptors_shape, scores, scores_dtype, scores_shape "
            "FROM features WHERE keyframe_id = ?",
            (key,),
        )
        if row is None:
            raise KeyError(f"no features of keyframe {keyframe_id} in the map")
        feats = features_from_row(row, self.max_keypoints)
        self._remember(key, feats)
        return feats

    def _stored_descriptors(self, descriptors: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
        arr = np.asarray(descriptors)
        if self.descriptor_dtype == "float16" and arr.dtype.kind == "f":
            return arr.astype(np.float16)
        return arr

    def _remember(self, key: int, feats: Features) -> None:
        if self._cache_size == 0:
            return
        self._cache[key] = feats
        self._cache.move_to_end(key)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)

    def vlad_descriptors(self) -> Iterator[tuple[int, int, npt.NDArray[np.float32]]]:
        """Yield ``(keyframe_id, stamp_ns, vlad)`` of every keyframe in id order."""
        rows = self._all(
            "SELECT k.id, k.stamp_ns, v.data, v.dtype, v.shape FROM keyframes k "
            "JOIN vlad v ON v.keyframe_id = k.id ORDER BY k.id"
        )
        for r in rows:
            yield int(r[0]), int(r[1]), decode_blob(r[2], r[3], r[4]).astype(np.float32, copy=False)
        if self.overflow is not None:
            for kid in sorted(self.overflow.vlad):
                yield kid, self.overflow.keyframes[kid].stamp_ns, self.overflow.vlad[kid]

    def embeddings(self) -> Iterator[tuple[int, npt.NDArray[np.float32]]]:
        """Yield ``(keyframe_id, embedding)`` of every keyframe that has one, in id order."""
        rows = self._all("SELECT keyframe_id, data, dtype, shape FROM embeddings ORDER BY keyframe_id")
        for r in rows:
            yield int(r[0]), decode_blob(r[1], r[2], r[3]).astype(np.float32, copy=False)
        if self.overflow is not None:
            yield from sorted(self.overflow.embeddings.items())

    def closures(self) -> list[LoopClosure]:
        """Return every stored loop closure ordered by query then match id."""
        rows = self._all("SELECT * FROM closures ORDER BY query_id, match_id")
        held = [] if self.overflow is None else list(self.overflow.closures.values())
        stored = [closure_from_row(r) for r in rows]
        return sorted(stored + held, key=lambda c: (c.query_id, c.match_id)) if held else stored
