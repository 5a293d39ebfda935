"""The map's adapted VLAD vocabulary: stored with the rows it encoded, swapped in one transaction.

A detector that adapts its vocabulary to the scene (:mod:`loopgnn_ros.core.vocabulary_adaptation`)
re-encodes every keyframe's VLAD row. The new vocabulary, the sha of the one it replaced and every new
row are written in one SQLite transaction, so a map holds either the old vocabulary's rows or the new
one's, never a mix; a restart reads the adapted vocabulary back from the map.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.map_schema import MapStoreError, decode_blob, float32_if_half
from loopgnn_ros.core.sqlite import encode_array, is_disk_full

if TYPE_CHECKING:
    from loopgnn_ros.core.store_overflow import MemoryOverflow

__all__ = ["VocabularyRows"]

_ADAPTED = "adapted"


class VocabularyRows:
    """What :class:`~loopgnn_ros.core.store.MapStore` adds for an adapted vocabulary (a mixin)."""

    _lock: threading.RLock
    _conn: sqlite3.Connection
    overflow: MemoryOverflow | None
    max_keypoints: int

    def adapted_vocabulary(self) -> tuple[bytes, str] | None:
        """Return the adapted vocabulary's ``.npz`` bytes and the sha of the vocabulary it replaced."""
        with self._lock:
            row = self._conn.execute("SELECT data FROM vocabulary WHERE name = ?", (_ADAPTED,)).fetchone()
            base = self._conn.execute(
                "SELECT value FROM metadata WHERE key = 'base_vocabulary_sha'"
            ).fetchone()
        if row is None:
            return None
        if base is None:
            raise MapStoreError("the map holds an adapted vocabulary without its base: the file is corrupt")
        return bytes(row[0]), str(base[0])

    def replace_vocabulary(
        self, data: bytes, sha: str, base_sha: str, rows: Mapping[int, npt.NDArray[np.float32]]
    ) -> None:
        """Store an adapted vocabulary and every keyframe's VLAD row encoded with it, in one transaction.

        Raises:
            MapStoreError: if ``rows`` does not cover the map's keyframes exactly, keyframes are held in
                memory after a full disk, or the disk refuses the write (the map keeps its old rows).
        """
        with self._lock:
            if self.overflow is not None:
                raise MapStoreError("the map's disk is full: its rows cannot be re-encoded")
            stored = {int(r[0]) for r in self._conn.execute("SELECT keyframe_id FROM vlad").fetchall()}
            if stored != set(rows):
                raise MapStoreError(
                    f"re-encoded rows cover {len(rows)} keyframes but the map holds {len(stored)}"
                )
            try:
                with self._conn:
                    self._conn.executemany(
                        "UPDATE vlad SET data = ?, dtype = ?, shape = ? WHERE keyframe_id = ?",
                        ((*encode_array(np.asarray(v, np.float32)), int(k)) for k, v in rows.items()),
                    )
                    self._conn.execute(
                        "INSERT OR REPLACE INTO vocabulary (name, data) VALUES (?, ?)", (_ADAPTED, data)
                    )
                    self._conn.executemany(
                        "INSERT OR REPLACE INTO metadata (key, value) VALUES (?, ?)",
                        [("vocabulary_sha", sha), ("base_vocabulary_sha", base_sha)],
                    )
            except sqlite3.OperationalError as exc:
                if not is_disk_full(exc):
                    raise
                raise MapStoreError(f"the disk is full ({exc}): the map keeps its old vocabulary") from exc

    def descriptor_sets(self, keyframe_ids: Sequence[int]) -> Iterator[tuple[int, npt.NDArray[np.generic]]]:
        """Yield ``(id, local descriptors)`` of the given keyframes, read past the feature cache.

        Safe from another thread than the detector's (each read holds the map's lock; the LRU cache of
        :meth:`~loopgnn_ros.core.store.MapStore.features` is not touched).
        """
        for kid in keyframe_ids:
            with self._lock:
                row = self._conn.execute(
                    "SELECT descriptors, descriptors_dtype, descriptors_shape FROM features "
                    "WHERE keyframe_id = ?",
                    (int(kid),),
                ).fetchone()
            if row is None:
                held = None if self.overflow is None else self.overflow.features.get(int(kid))
                if held is None:
                    raise KeyError(f"no features of keyframe {kid} in the map")
                yield int(kid), held.descriptors
                continue
            yield int(kid), float32_if_half(decode_blob(row[0], row[1], row[2], self.max_keypoints))
