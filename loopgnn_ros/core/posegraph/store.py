"""Append-only SQLite log of pose-graph measurements (keyframes and loop closures).

The log holds measurements, not estimates: replaying it through :class:`~loopgnn_ros.core.posegraph.PoseGraph`
rebuilds the same graph. Arrays are stored as little-endian float64 blobs (no pickle); every statement uses
bound parameters; the database runs in WAL mode so a reader never blocks the writer (the shared layer is
:mod:`loopgnn_ros.core.sqlite`). A file of another kind or version is refused before anything is
written to it, and so is a file another process holds (``<file>.lock``) or a read-only or full file system.
When the disk fills up during a run, the first refused write is logged, later ones are only counted, and the
file keeps the measurements before it (a consistent prefix, which a restart rebuilds); the graph in memory
goes on with everything.

The table ``loop_forms`` keeps how each loop entered the graph (:class:`LoopForm`: as measured, rotation
only, or failed in iSAM2 and left out), so a rebuild repeats those decisions instead of making them again
on a slightly different estimate. It was added within version 1: a file without it is read as before (every
loop as measured, decided afresh), and older code reading a newer file ignores it.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from loopgnn_ros.core.posegraph.errors import PoseGraphStoreError
from loopgnn_ros.core.posegraph.results import LoopForm
from loopgnn_ros.core.sqlite import (
    StorageError,
    connect,
    enable_wal,
    float64_array,
    float64_blob,
    is_disk_full,
    is_storage_fault,
    lock_file,
    read_version,
    table_names,
    version_text,
)
from loopgnn_ros.core.types import Keyframe, LoopClosure

__all__ = ["SCHEMA_VERSION", "PoseGraphStore"]

_LOG = logging.getLogger(__name__)

_FORMAT = "loopgnn_posegraph"
#: bumped whenever the table layout changes (stored as the text ``"1"``, as it always was)
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS keyframes (
    seq INTEGER NOT NULL UNIQUE,
    id INTEGER PRIMARY KEY,
    stamp_ns INTEGER NOT NULL,
    pose BLOB NOT NULL,
    covariance BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS session_starts (keyframe_id INTEGER PRIMARY KEY, session INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS loops (
    seq INTEGER PRIMARY KEY,
    query_id INTEGER NOT NULL,
    match_id INTEGER NOT NULL,
    query_stamp_ns INTEGER NOT NULL,
    match_stamp_ns INTEGER NOT NULL,
    t_query_match BLOB NOT NULL,
    metric_scale INTEGER NOT NULL,
    covariance BLOB NOT NULL,
    score REAL NOT NULL,
    inlier_ratio REAL NOT NULL,
    inliers INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS loop_forms (
    query_id INTEGER NOT NULL,
    match_id INTEGER NOT NULL,
    form TEXT NOT NULL,
    PRIMARY KEY (query_id, match_id)
);
"""

_SET_FORM = (
    "INSERT INTO loop_forms (query_id, match_id, form) VALUES (?, ?, ?) "
    "ON CONFLICT(query_id, match_id) DO UPDATE SET form = excluded.form"
)


def _array(blob: bytes, shape: tuple[int, ...], path: Path, what: str) -> np.ndarray:
    array = float64_array(blob, shape)
    if array is None:
        expected = int(np.prod(shape)) * 8
        raise PoseGraphStoreError(
            f"{path}: corrupt {what} record ({len(blob) if isinstance(blob, bytes) else type(blob)} bytes, "
            f"expected {expected}); delete the file to start a new graph"
        )
    return array


class PoseGraphStore:
    """Append keyframes and loop closures to a SQLite file and read them back in insertion order.

    The connection may be used from any thread, one at a time (the pose graph node serialises its worker
    and its service behind one lock), like the map store's.

    Args:
        path: the SQLite file (created if missing).
        min_free_bytes: refuse a file system with less free space than this.

    Attributes:
        write_failures: measurements not written because the disk was full (the graph still has them).
    """

    def __init__(self, path: Path, *, min_free_bytes: int = 0) -> None:
        self.path = Path(path)
        self.write_failures = 0
        self._disk_full = False
        try:
            self._lock = lock_file(self.path, min_free_bytes=min_free_bytes)
        except StorageError as exc:
            raise PoseGraphStoreError(f"cannot open the pose graph: {exc}") from None
        try:
            self._conn = connect(self.path, check_same_thread=False)
        except (OSError, sqlite3.Error) as exc:
            self._lock.close()
            raise PoseGraphStoreError(f"cannot open pose-graph file {self.path}: {exc}") from exc
        try:
            fresh = self._check()
            enable_wal(self._conn)
            self._init(fresh)
        except sqlite3.DatabaseError as exc:
            self.close()
            if isinstance(exc, sqlite3.OperationalError) and is_storage_fault(exc):
                raise PoseGraphStoreError(
                    f"cannot write the pose graph {self.path} ({exc}): its file system is read-only or full; "
                    "point map_path at a writable file system with free space"
                ) from exc
            raise PoseGraphStoreError(
                f"{self.path} is not a readable pose-graph database ({exc}); delete it or pass another path"
            ) from exc
        except PoseGraphStoreError:
            self.close()
            raise
        self._next_seq = self._max_seq() + 1

    def _check(self) -> bool:
        """Refuse a file of another kind or version before anything is written to it; True if it is new."""
        tables = table_names(self._conn)
        if tables and "meta" not in tables:
            raise PoseGraphStoreError(
                f"{self.path} is an SQLite file of another kind (tables {sorted(tables)}); "
                "pass a new path for the pose graph"
            )
        meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall()) if tables else {}
        if meta and (meta.get("format") != _FORMAT or read_version(meta.get("version")) != SCHEMA_VERSION):
            raise PoseGraphStoreError(
                f"{self.path} has format {meta.get('format')!r} version {meta.get('version')!r}, "
                f"expected {_FORMAT!r} version {version_text(SCHEMA_VERSION)!r}; pass a new path"
            )
        return not meta

    def _init(self, fresh: bool) -> None:
        with self._conn:
            self._conn.executescript(_SCHEMA)
            if fresh:
                self._conn.executemany(
                    "INSERT INTO meta (key, value) VALUES (?, ?)",
                    [("format", _FORMAT), ("version", version_text(SCHEMA_VERSION))],
                )

    def _max_seq(self) -> int:
        row = self._conn.execute(
            "SELECT MAX(s) FROM (SELECT MAX(seq) AS s FROM keyframes UNION ALL SELECT MAX(seq) FROM loops)"
        ).fetchone()
        return -1 if row is None or row[0] is None else int(row[0])

    def extrinsic(self) -> np.ndarray | None:
        """Return the stored camera extrinsic ``T_body_camera`` (4x4), or None if none was stored."""
        row = self._conn.execute("SELECT value FROM meta WHERE key = 'body_t_camera'").fetchone()
        if row is None:
            return None
        try:
            values = np.array([float(v) for v in str(row[0]).split()], dtype=np.float64)
        except ValueError as exc:
            raise PoseGraphStoreError(f"{self.path}: corrupt body_t_camera entry; delete the file") from exc
        if values.shape != (16,):
            raise PoseGraphStoreError(f"{self.path}: corrupt body_t_camera entry; delete the file")
        return values.reshape(4, 4)

    def set_extrinsic(self, body_t_camera: np.ndarray) -> None:
        """Store the camera extrinsic the loop closures are interpreted with."""
        text = " ".join(repr(float(v)) for v in np.asarray(body_t_camera, dtype=np.float64).ravel())
        with self._conn:
            self._conn.execute(
                "INSERT INTO meta (key, value) VALUES ('body_t_camera', ?) "
                "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                (text,),
            )

    def _write(
        self, what: str, statements: list[tuple[str, tuple[object, ...]]], *, record: bool = True
    ) -> None:
        """Run a record's statements in one transaction; on a full disk, count it and write nothing more.

        ``record``: the statements append a measurement, which takes the next sequence number and is counted
        in ``write_failures`` when refused (a loop's later change of form is not).
        """
        if self._disk_full:
            self.write_failures += int(record)
            return
        try:
            with self._conn:
                for sql, params in statements:
                    self._conn.execute(sql, params)
        except sqlite3.OperationalError as exc:
            if not is_disk_full(exc):
                raise
            self._disk_full = True
            self.write_failures += int(record)
            _LOG.error(
                "the disk of the pose graph %s is full (%s writing %s): the file keeps the measurements "
                "before it, the graph in memory goes on with everything",
                self.path,
                exc,
                what,
            )
            return
        self._next_seq += int(record)

    def append_keyframe(self, keyframe: Keyframe, *, new_session: bool = False) -> None:
        """Append one keyframe (odometry pose and covariance; ``new_session``: it starts a session)."""
        statements: list[tuple[str, tuple[object, ...]]] = [
            (
                "INSERT INTO keyframes (seq, id, stamp_ns, pose, covariance) VALUES (?, ?, ?, ?, ?)",
                (
                    self._next_seq,
                    int(keyframe.id),
                    int(keyframe.stamp_ns),
                    float64_blob(keyframe.pose, (4, 4)),
                    float64_blob(keyframe.covariance, (6, 6)),
                ),
            )
        ]
        if new_session:
            statements.append(
                ("INSERT INTO session_starts VALUES (?, ?)", (int(keyframe.id), int(keyframe.session)))
            )
        self._write(f"keyframe {keyframe.id}", statements)

    def append_loop(self, closure: LoopClosure, form: LoopForm = LoopForm.AS_MEASURED) -> None:
        """Append one loop closure and the form it entered the graph in, in one transaction."""
        pair = (int(closure.query_id), int(closure.match_id))
        self._write(
            f"loop closure {closure.query_id} -> {closure.match_id}",
            [
                (
                    "INSERT INTO loops (seq, query_id, match_id, query_stamp_ns, match_stamp_ns, "
                    "t_query_match, metric_scale, covariance, score, inlier_ratio, inliers) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        self._next_seq,
                        int(closure.query_id),
                        int(closure.match_id),
                        int(closure.query_stamp_ns),
                        int(closure.match_stamp_ns),
                        float64_blob(closure.T_query_match, (4, 4)),
                        int(bool(closure.metric_scale)),
                        float64_blob(closure.covariance, (6, 6)),
                        float(closure.score),
                        float(closure.inlier_ratio),
                        int(closure.inliers),
                    ),
                ),
                (_SET_FORM, (*pair, form.value)),
            ],
        )

    def set_loop_form(self, query_id: int, match_id: int, form: LoopForm) -> None:
        """Record a new form of a stored loop closure (e.g. ``FAILED`` after iSAM2 rolled it back)."""
        what = f"the form of loop closure {query_id} -> {match_id}"
        self._write(what, [(_SET_FORM, (int(query_id), int(match_id), form.value))], record=False)

    def loop_forms(self) -> dict[tuple[int, int], LoopForm]:
        """Return the stored form of each loop closure by ``(query_id, match_id)``."""
        try:
            rows = self._conn.execute("SELECT query_id, match_id, form FROM loop_forms").fetchall()
        except sqlite3.DatabaseError as exc:
            raise PoseGraphStoreError(
                f"{self.path}: cannot read loop forms ({exc}); delete the file"
            ) from exc
        forms: dict[tuple[int, int], LoopForm] = {}
        for q, m, form in rows:
            try:
                forms[int(q), int(m)] = LoopForm(form)
            except ValueError:
                raise PoseGraphStoreError(
                    f"{self.path}: corrupt loop form {form!r} of loop {q} -> {m}; delete the file"
                ) from None
        return forms

    def records(self) -> Iterator[Keyframe | LoopClosure]:
        """Yield every stored keyframe and loop closure in insertion order."""
        try:
            keyframes = self._conn.execute(
                "SELECT seq, id, stamp_ns, pose, covariance FROM keyframes ORDER BY seq"
            ).fetchall()
            starts = dict(self._conn.execute("SELECT keyframe_id, session FROM session_starts").fetchall())
            loops = self._conn.execute(
                "SELECT seq, query_id, match_id, query_stamp_ns, match_stamp_ns, t_query_match, "
                "metric_scale, covariance, score, inlier_ratio, inliers FROM loops ORDER BY seq"
            ).fetchall()
        except sqlite3.DatabaseError as exc:
            raise PoseGraphStoreError(f"{self.path}: cannot read records ({exc}); delete the file") from exc
        items: list[tuple[int, Keyframe | LoopClosure]] = []
        session = 0
        for seq, kf_id, stamp, pose, cov in keyframes:
            session = int(starts.get(kf_id, session))
            items.append(
                (
                    int(seq),
                    Keyframe(
                        id=int(kf_id),
                        stamp_ns=int(stamp),
                        pose=_array(pose, (4, 4), self.path, "keyframe pose"),
                        covariance=_array(cov, (6, 6), self.path, "keyframe covariance"),
                        session=session,
                    ),
                )
            )
        for seq, q, m, qs, ms, t, metric, cov, score, ratio, inliers in loops:
            items.append(
                (
                    int(seq),
                    LoopClosure(
                        query_id=int(q),
                        match_id=int(m),
                        query_stamp_ns=int(qs),
                        match_stamp_ns=int(ms),
                        T_query_match=_array(t, (4, 4), self.path, "loop transform"),
                        metric_scale=bool(metric),
                        covariance=_array(cov, (6, 6), self.path, "loop covariance"),
                        score=float(score),
                        inlier_ratio=float(ratio),
                        inliers=int(inliers),
                    ),
                )
            )
        items.sort(key=lambda item: item[0])
        _LOG.debug("read %d records from %s", len(items), self.path)
        yield from (record for _, record in items)

    def close(self) -> None:
        """Close the database connection and release the file's lock."""
        conn = getattr(self, "_conn", None)
        if conn is not None:
            conn.close()
        self._lock.close()
