"""Persistent keyframe map in SQLite: keyframes, local features, VLAD descriptors, embeddings, closures.

Arrays are stored as raw bytes next to their dtype and shape (no pickle, see :mod:`loopgnn_ros.core.sqlite`);
every statement uses bound parameters. Local features stay on disk and are read back only for verification,
through a small LRU cache. A file map runs in WAL mode; an empty path keeps the map in memory. A file that is
not a loopgnn map of this schema is refused before anything is written to it.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.sqlite import (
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
from loopgnn_ros.core.types import Features, Keyframe, LoopClosure

__all__ = ["SCHEMA_VERSION", "MapMetadata", "MapStore", "MapStoreError"]

_LOG = logging.getLogger(__name__)

#: bumped whenever the table layout changes; an older map must be rebuilt
SCHEMA_VERSION = 1

#: how float local descriptors may be stored (``MapStore(descriptor_dtype=...)``); read back as float32
DESCRIPTOR_DTYPES = ("float32", "float16")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS metadata (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS keyframes (
    id INTEGER PRIMARY KEY, stamp_ns INTEGER NOT NULL, pose BLOB NOT NULL, covariance BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS features (
    keyframe_id INTEGER PRIMARY KEY REFERENCES keyframes(id), width INTEGER NOT NULL, height INTEGER NOT NULL,
    keypoints BLOB NOT NULL, keypoints_dtype TEXT NOT NULL, keypoints_shape TEXT NOT NULL,
    descriptors BLOB NOT NULL, descriptors_dtype TEXT NOT NULL, descriptors_shape TEXT NOT NULL,
    scores BLOB NOT NULL, scores_dtype TEXT NOT NULL, scores_shape TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS vlad (
    keyframe_id INTEGER PRIMARY KEY REFERENCES keyframes(id),
    data BLOB NOT NULL, dtype TEXT NOT NULL, shape TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS embeddings (
    keyframe_id INTEGER PRIMARY KEY REFERENCES keyframes(id),
    data BLOB NOT NULL, dtype TEXT NOT NULL, shape TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS closures (
    query_id INTEGER NOT NULL, match_id INTEGER NOT NULL, query_stamp_ns INTEGER NOT NULL,
    match_stamp_ns INTEGER NOT NULL, transform BLOB NOT NULL, metric_scale INTEGER NOT NULL,
    covariance BLOB NOT NULL, score REAL NOT NULL, inlier_ratio REAL NOT NULL, inliers INTEGER NOT NULL,
    PRIMARY KEY (query_id, match_id));
"""


class MapStoreError(RuntimeError):
    """A map file is corrupt, foreign, or was built with another extractor or vocabulary."""


@dataclass(frozen=True)
class MapMetadata:
    """What a map was built with; checked when an existing map is reopened."""

    extractor: str
    vocabulary_sha: str
    descriptor_dim: int = 0


def _decode(data: bytes, dtype: str, shape: str) -> npt.NDArray[np.generic]:
    try:
        return decode_array(data, dtype, shape)
    except BlobError as exc:
        raise MapStoreError(f"map holds {exc}") from exc


def _float32_if_half(array: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    return array.astype(np.float32) if array.dtype == np.float16 else array


def _matrix(data: bytes, n: int) -> npt.NDArray[np.float64]:
    arr = float64_array(data, (n, n))
    if arr is None:
        values = len(data) // 8 if isinstance(data, bytes) else 0
        raise MapStoreError(f"map holds a {n}x{n} matrix of {values} values: the file is corrupt")
    return arr


class MapStore:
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

    Raises:
        MapStoreError: if the file is not a loopgnn map, is corrupt, or was built with another
            schema, extractor or vocabulary.
    """

    def __init__(
        self,
        path: Path | str | None = None,
        metadata: MapMetadata | None = None,
        *,
        cache_size: int = 16,
        descriptor_dtype: str = "float32",
    ) -> None:
        if descriptor_dtype not in DESCRIPTOR_DTYPES:
            raise ValueError(
                f"unknown descriptor_dtype {descriptor_dtype!r}: choose {' or '.join(DESCRIPTOR_DTYPES)}"
            )
        self.descriptor_dtype = descriptor_dtype
        self.path = Path(path) if path else None
        self._cache: OrderedDict[int, Features] = OrderedDict()
        self._cache_size = max(0, int(cache_size))
        self._lock = threading.RLock()
        existed = self.path is not None and self.path.exists() and self.path.stat().st_size > 0
        self._conn = connect(self.path, check_same_thread=False)
        try:
            self._open(existed, metadata)
        except sqlite3.DatabaseError as exc:
            self._conn.close()
            raise MapStoreError(
                f"map file {self.path} is not a readable SQLite database ({exc}): "
                "move it away or point map_path at a new file"
            ) from exc
        except MapStoreError:
            self._conn.close()
            raise

    def _open(self, existed: bool, metadata: MapMetadata | None) -> None:
        conn = self._conn
        if existed:
            self._check_existing()
        if self.path is not None:
            enable_wal(conn)
        conn.executescript(_SCHEMA)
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
            self._add(keyframe, features, vlad, embedding)

    def _add(
        self,
        keyframe: Keyframe,
        features: Features,
        vlad: npt.NDArray[np.float32],
        embedding: npt.NDArray[np.float32] | None,
    ) -> None:
        last = self.max_id()
        if last is not None and keyframe.id <= last:
            raise ValueError(f"keyframe id {keyframe.id} must be greater than the last stored id {last}")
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
        self._remember(int(keyframe.id), features)

    def add_closure(self, closure: LoopClosure) -> None:
        """Store (or replace) one loop closure."""
        t = float64_blob(closure.T_query_match, (4, 4))
        cov = float64_blob(closure.covariance, (6, 6))
        with self._lock, self._conn:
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
        """Commit and checkpoint the write-ahead log into the main file."""
        with self._lock:
            self._conn.commit()
            if self.path is not None:
                self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def close(self) -> None:
        """Flush and close the database."""
        with self._lock:
            try:
                self.flush()
            finally:
                self._conn.close()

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

    def __len__(self) -> int:
        """Return the number of stored keyframes."""
        return int(self._all("SELECT COUNT(*) FROM keyframes")[0][0])

    def max_id(self) -> int | None:
        """Return the largest stored keyframe id, or None for an empty map."""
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
        row = self._one(
            "SELECT id, stamp_ns, pose, covariance FROM keyframes WHERE id = ?", (int(keyframe_id),)
        )
        if row is None:
            raise KeyError(f"no keyframe {keyframe_id} in the map")
        return Keyframe(int(row[0]), int(row[1]), _matrix(row[2], 4), _matrix(row[3], 6))

    def keyframes(self) -> list[Keyframe]:
        """Return every stored keyframe in id order."""
        rows = self._all("SELECT id, stamp_ns, pose, covariance FROM keyframes ORDER BY id")
        return [Keyframe(int(r[0]), int(r[1]), _matrix(r[2], 4), _matrix(r[3], 6)) for r in rows]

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
        row = self._one(
            "SELECT width, height, keypoints, keypoints_dtype, keypoints_shape, descriptors, "
            "descriptors_dtype, descriptors_shape, scores, scores_dtype, scores_shape "
            "FROM features WHERE keyframe_id = ?",
            (key,),
        )
        if row is None:
            raise KeyError(f"no features of keyframe {keyframe_id} in the map")
        feats = Features(
            keypoints=_decode(row[2], row[3], row[4]).astype(np.float32, copy=False),
            descriptors=_float32_if_half(_decode(row[5], row[6], row[7])),  # type: ignore[arg-type]
            scores=_decode(row[8], row[9], row[10]).astype(np.float32, copy=False),
            image_size=(int(row[0]), int(row[1])),
        )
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
            yield int(r[0]), int(r[1]), _decode(r[2], r[3], r[4]).astype(np.float32, copy=False)

    def embeddings(self) -> Iterator[tuple[int, npt.NDArray[np.float32]]]:
        """Yield ``(keyframe_id, embedding)`` of every keyframe that has one, in id order."""
        rows = self._all("SELECT keyframe_id, data, dtype, shape FROM embeddings ORDER BY keyframe_id")
        for r in rows:
            yield int(r[0]), _decode(r[1], r[2], r[3]).astype(np.float32, copy=False)

    def closures(self) -> list[LoopClosure]:
        """Return every stored loop closure ordered by query then match id."""
        rows = self._all("SELECT * FROM closures ORDER BY query_id, match_id")
        return [
            LoopClosure(
                query_id=int(r[0]),
                match_id=int(r[1]),
                query_stamp_ns=int(r[2]),
                match_stamp_ns=int(r[3]),
                T_query_match=_matrix(r[4], 4),
                metric_scale=bool(r[5]),
                covariance=_matrix(r[6], 6),
                score=float(r[7]),
                inlier_ratio=float(r[8]),
                inliers=int(r[9]),
            )
            for r in rows
        ]
