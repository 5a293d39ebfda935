"""The SQLite layer shared by the map store and the pose-graph store.

Both stores open a file (or memory), refuse a file of another kind before writing anything to it, hold an
exclusive lock on ``<file>.lock`` while open (a second process on the same file is refused; the kernel
releases the lock of a killed process), refuse a read-only or nearly full file system at start-up, run in
WAL mode so a reader never blocks the writer, keep an integer schema version as text in a key/value table,
and store numpy arrays as raw bytes. No pickle is involved: a blob is read back with ``np.frombuffer``
against a whitelisted dtype and a known shape, so it can only ever be numbers.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import math
import os
import shutil
import sqlite3
import threading
from pathlib import Path
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

_LOG = logging.getLogger(__name__)

__all__ = [
    "ARRAY_DTYPES",
    "BlobError",
    "StorageError",
    "WalCheckpointer",
    "commit_and_truncate_log",
    "connect",
    "decode_array",
    "enable_wal",
    "encode_array",
    "float64_array",
    "float64_blob",
    "integrity_problem",
    "is_disk_full",
    "is_storage_fault",
    "lock_file",
    "read_version",
    "table_names",
    "version_text",
]

#: dtypes a typed array blob may hold (anything else, ``object`` above all, is refused both ways)
ARRAY_DTYPES = frozenset({"float16", "float32", "float64", "uint8", "int64", "int32", "uint16"})

_F8 = np.dtype("<f8")


class BlobError(ValueError):
    """Raised for a stored array whose dtype is not allowed or whose size disagrees with its shape."""


class StorageError(RuntimeError):
    """Raised when the file system refuses a database: read-only, full, or the file is in use elsewhere."""


#: errno values of a file system that refuses writes (read-only, full, over quota, no permission, I/O)
_STORAGE_ERRNOS = frozenset({errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EIO})
#: SQLite's messages for the same faults (it maps ENOSPC to SQLITE_FULL, EROFS to SQLITE_READONLY)
_FULL_MESSAGES = ("database or disk is full",)
_STORAGE_MESSAGES = (*_FULL_MESSAGES, "readonly database", "unable to open database file", "disk i/o error")


def is_disk_full(exc: BaseException) -> bool:
    """Return True for the error of a full file system (``OSError(ENOSPC)`` or SQLite's SQLITE_FULL)."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    return isinstance(exc, sqlite3.OperationalError) and any(m in str(exc).lower() for m in _FULL_MESSAGES)


def is_storage_fault(exc: BaseException) -> bool:
    """Return True if ``exc`` says the file system refused a write (read-only, full, permission, I/O)."""
    if isinstance(exc, OSError):
        return exc.errno in _STORAGE_ERRNOS
    return isinstance(exc, sqlite3.OperationalError) and any(m in str(exc).lower() for m in _STORAGE_MESSAGES)


def _open_lock(lock_path: Path) -> BinaryIO:
    return open(lock_path, "a+b")


def lock_file(path: Path, *, min_free_bytes: int = 0) -> BinaryIO:
    """Check the file system of ``path`` and take an exclusive lock on ``<path>.lock``.

    The returned handle holds the lock until it is closed (or the process dies). The lock file records
    the holder's pid, for the message a second process gets.

    Raises:
        StorageError: if the folder cannot be created, fewer than ``min_free_bytes`` are free, the file
            system refuses the lock file (read-only, full) or another process holds the lock.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(f"cannot create the folder of {path}: {exc.strerror or exc}") from exc
    free = shutil.disk_usage(path.parent).free
    if free < min_free_bytes:
        raise StorageError(
            f"only {free / 1e6:.1f} MB free on the file system of {path} ({min_free_bytes / 1e6:.1f} MB "
            "required): free some space or put the file on another disk"
        )
    lock_path = path.with_name(path.name + ".lock")
    try:
        handle = _open_lock(lock_path)
    except OSError as exc:
        raise StorageError(
            f"cannot write {lock_path} ({exc.strerror or exc}): the file system of {path} is read-only or "
            "full; put the file on a writable file system"
        ) from exc
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read(64).decode("ascii", "replace").strip()
        handle.close()
        raise StorageError(
            f"{path} is in use by another process ({holder or 'unknown pid'} holds {lock_path}): "
            "stop it or use another file"
        ) from None
    try:
        handle.truncate(0)
        handle.write(f"pid {os.getpid()}".encode("ascii"))
        handle.flush()
    except OSError:
        pass  # the lock is what counts; the pid is only for the message
    return handle


# ---------------------------------------------------------------------- connections
def connect(path: Path | None, *, check_same_thread: bool = True) -> sqlite3.Connection:
    """Open the database at ``path`` (creating its folder), or an in-memory one for None.

    Raises:
        OSError: if the folder cannot be created.
        sqlite3.Error: if SQLite cannot open the file.
    """
    if path is None:
        return sqlite3.connect(":memory:", check_same_thread=check_same_thread)
    path.parent.mkdir(parents=True, exist_ok=True)
    return sqlite3.connect(str(path), check_same_thread=check_same_thread)


def enable_wal(conn: sqlite3.Connection) -> None:
    """Switch a file database to WAL mode with ``synchronous=NORMAL`` (the first write to the file)."""
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")


class WalCheckpointer:
    """Checkpoint a WAL database's log on a thread of its own, so that no commit waits for it.

    SQLite's automatic checkpoint runs inside the commit that takes the log past 1000 pages: with map
    keyframes of ~0.55 MB that is every seventh keyframe, whose commit it stalled for ~28 ms (copying the
    log into the file and syncing it; README "Performance"). The writer's connection gets
    ``wal_autocheckpoint=0`` and this thread runs a PASSIVE checkpoint, which never blocks a writer or a
    reader, after writes (:meth:`poke`), at most every ``period_s``. Nothing committed is at risk: the log
    is part of the database until it is checkpointed, and a closing store still truncates it.
    """

    def __init__(self, path: Path, writer: sqlite3.Connection, period_s: float = 0.25) -> None:
        writer.execute("PRAGMA wal_autocheckpoint=0")
        self.path = Path(path)
        self.period_s = float(period_s)
        self.checkpoints = 0
        self.failures = 0
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="loopgnn-wal-checkpoint", daemon=True)
        self._thread.start()

    def poke(self) -> None:
        """Note a commit: the log is checkpointed soon."""
        self._wake.set()

    def stop(self) -> None:
        """Stop the thread (its checkpoint in progress finishes first)."""
        self._stopping.set()
        self._wake.set()
        self._thread.join()

    def _run(self) -> None:
        conn = sqlite3.connect(str(self.path))
        try:
            while True:
                self._wake.wait()
                if self._stopping.is_set():
                    return
                self._wake.clear()
                self._checkpoint(conn)
                if self._stopping.wait(self.period_s):
                    return
        finally:
            conn.close()

    def _checkpoint(self, conn: sqlite3.Connection) -> None:
        try:
            conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
            self.checkpoints += 1
        except sqlite3.Error as exc:  # a full disk: the log keeps it all until a checkpoint succeeds
            self.failures += 1
            if self.failures == 1:
                _LOG.warning("%s: the write-ahead log was not checkpointed (%s); retrying", self.path, exc)


def commit_and_truncate_log(conn: sqlite3.Connection, path: Path | None, what: str) -> None:
    """Commit, then checkpoint the write-ahead log into the file at ``path`` and truncate it (None: memory).

    On a full disk the checkpoint cannot grow the file: what is committed stays in the log, which SQLite
    reads back on the next open, so nothing committed is lost; that is logged and not raised.

    Raises:
        sqlite3.OperationalError: if the file system refuses the commit for another reason.
    """
    try:
        conn.commit()
        if path is not None:
            conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    except sqlite3.OperationalError as exc:
        if not is_disk_full(exc):
            raise
        _LOG.warning("%s %s: disk full, the write-ahead log was not checkpointed (%s)", what, path, exc)


def table_names(conn: sqlite3.Connection) -> set[str]:
    """Return the names of the tables in the database (read only)."""
    return {str(row[0]) for row in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}


def integrity_problem(conn: sqlite3.Connection) -> str | None:
    """Return what ``PRAGMA quick_check`` found wrong with the database, or None if it is ``ok``."""
    row = conn.execute("PRAGMA quick_check").fetchone()
    if row is not None and row[0] == "ok":
        return None
    return "no answer" if row is None else str(row[0])


# ---------------------------------------------------------------------- schema versions
def version_text(version: int) -> str:
    """Return a schema version as the text stored in a key/value table."""
    return str(int(version))


def read_version(value: object) -> int | None:
    """Return the schema version a stored value holds, or None if it is missing or not a plain integer.

    Versions are stored as decimal text (``"1"``), which is what both stores have always written.
    """
    if isinstance(value, str) and value.isascii() and value.isdigit() and value == str(int(value)):
        return int(value)
    return None


# ---------------------------------------------------------------------- arrays
def encode_array(array: npt.NDArray[np.generic]) -> tuple[bytes, str, str]:
    """Return an array as ``(raw bytes, dtype name, comma-separated shape)``.

    Raises:
        ValueError: if the dtype is not one of :data:`ARRAY_DTYPES`.
    """
    arr = np.ascontiguousarray(array)
    dtype = arr.dtype.name
    if dtype not in ARRAY_DTYPES:
        raise ValueError(f"cannot store arrays of dtype {dtype}: use one of {sorted(ARRAY_DTYPES)}")
    return arr.tobytes(), dtype, ",".join(str(int(n)) for n in arr.shape)


def decode_array(data: bytes, dtype: str, shape: str, *, max_rows: int = 0) -> npt.NDArray[np.generic]:
    """Return the array that :func:`encode_array` stored (a copy, not a view on ``data``).

    The header (dtype, shape) is checked before any array is allocated: ``max_rows`` > 0 bounds the first
    dimension (e.g. the keypoints of one map entry), and the blob must fill the shape exactly.

    Raises:
        BlobError: if the dtype is not one of :data:`ARRAY_DTYPES`, the shape is not non-negative integers,
            its first dimension exceeds ``max_rows`` or the data does not fill the shape.
    """
    if dtype not in ARRAY_DTYPES:
        raise BlobError(f"an array of unsupported dtype {dtype!r}: the file is corrupt")
    if not isinstance(shape, str):
        raise BlobError(f"an array whose shape is a {type(shape).__name__}, not text: the file is corrupt")
    try:
        dims = tuple(int(n) for n in shape.split(",")) if shape else ()
    except ValueError:
        raise BlobError(f"an array of shape {shape!r}: the file is corrupt") from None
    if any(n < 0 for n in dims):
        raise BlobError(f"an array of shape {dims}: the file is corrupt")
    if max_rows > 0 and dims and dims[0] > max_rows:
        raise BlobError(f"an array of {dims[0]} rows, more than the {max_rows} allowed")
    kind = np.dtype(dtype)
    expected = math.prod(dims)  # Python integers: a hostile shape cannot overflow to a small size
    if not isinstance(data, bytes) or len(data) != expected * kind.itemsize:
        values = len(data) // kind.itemsize if isinstance(data, bytes) else 0
        raise BlobError(f"an array of {values} values where shape {dims} says otherwise")
    return np.frombuffer(data, dtype=kind).reshape(dims).copy()


def float64_blob(array: npt.ArrayLike, shape: tuple[int, ...]) -> bytes:
    """Return an array of the given shape as little-endian float64 bytes."""
    return np.ascontiguousarray(np.asarray(array, dtype=_F8).reshape(shape)).tobytes()


def float64_array(blob: object, shape: tuple[int, ...]) -> npt.NDArray[np.float64] | None:
    """Return the float64 array :func:`float64_blob` stored, or None if ``blob`` is not exactly that size."""
    if not isinstance(blob, bytes) or len(blob) != int(np.prod(shape)) * _F8.itemsize:
        return None
    return np.frombuffer(blob, dtype=_F8).reshape(shape).astype(np.float64)
