"""The map's SQLite layout, its metadata and the checks that turn stored rows back into values."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.sqlite import BlobError, decode_array, float64_array
from loopgnn_ros.core.types import Features, LoopClosure

__all__ = [
    "DESCRIPTOR_DTYPES",
    "SCHEMA",
    "SCHEMA_VERSION",
    "MapMetadata",
    "MapStoreError",
    "closure_from_row",
    "decode_blob",
    "features_from_row",
    "float32_if_half",
    "matrix_from_blob",
]

#: bumped whenever the table layout changes; an older map must be rebuilt
SCHEMA_VERSION = 1

#: how float local descriptors may be stored (``MapStore(descriptor_dtype=...)``); read back as float32
DESCRIPTOR_DTYPES = ("float32", "float16")

SCHEMA = """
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
CREATE TABLE IF NOT EXISTS session_starts (keyframe_id INTEGER PRIMARY KEY, session INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS vocabulary (name TEXT PRIMARY KEY, data BLOB NOT NULL);
"""


class MapStoreError(RuntimeError):
    """A map file is corrupt, foreign, or was built with another extractor or vocabulary."""


@dataclass(frozen=True)
class MapMetadata:
    """What a map was built with; checked when an existing map is reopened."""

    extractor: str
    vocabulary_sha: str
    descriptor_dim: int = 0


def decode_blob(data: bytes, dtype: str, shape: str, max_rows: int = 0) -> npt.NDArray[np.generic]:
    """Return a stored array; raise MapStoreError if its blob disagrees with its header or is too long."""
    try:
        return decode_array(data, dtype, shape, max_rows=max_rows)
    except BlobError as exc:
        raise MapStoreError(f"map holds {exc}") from exc


def float32_if_half(array: npt.NDArray[np.generic]) -> npt.NDArray[np.generic]:
    """Return float16 descriptors as float32 (what the map hands out), anything else unchanged."""
    return array.astype(np.float32) if array.dtype == np.float16 else array


def matrix_from_blob(data: bytes, n: int) -> npt.NDArray[np.float64]:
    """Return a stored n x n float64 matrix; raise MapStoreError if the blob is not that size."""
    arr = float64_array(data, (n, n))
    if arr is None:
        values = len(data) // 8 if isinstance(data, bytes) else 0
        raise MapStoreError(f"map holds a {n}x{n} matrix of {values} values: the file is corrupt")
    return arr


def features_from_row(row: Any, max_keypoints: int = 0) -> Features:
    """Return the features of one ``features`` row (width, height, then the three arrays' blob, dtype, shape).

    Raises:
        MapStoreError: if a blob disagrees with its header or holds more than ``max_keypoints`` (> 0) rows.
    """
    return Features(
        keypoints=decode_blob(row[2], row[3], row[4], max_keypoints).astype(np.float32, copy=False),
        descriptors=float32_if_half(decode_blob(row[5], row[6], row[7], max_keypoints)),  # type: ignore[arg-type]
        scores=decode_blob(row[8], row[9], row[10], max_keypoints).astype(np.float32, copy=False),
        image_size=(int(row[0]), int(row[1])),
    )


def closure_from_row(r: Any) -> LoopClosure:
    """Return the loop closure of one ``closures`` row.

    Raises:
        MapStoreError: if a matrix blob is not the size its shape says.
    """
    return LoopClosure(
        query_id=int(r[0]),
        match_id=int(r[1]),
        query_stamp_ns=int(r[2]),
        match_stamp_ns=int(r[3]),
        T_query_match=matrix_from_blob(r[4], 4),
        metric_scale=bool(r[5]),
        covariance=matrix_from_blob(r[6], 6),
        score=float(r[7]),
        inlier_ratio=float(r[8]),
        inliers=int(r[9]),
    )
