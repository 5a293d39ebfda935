"""On-disk cache of extracted keyframes, so training and evaluation do not re-read bags.

One entry per (source, parameters) under the cache root::

    <root>/<name>-<key>/
        meta.json        format, version, source fingerprint (path, size, mtime), parameters, intrinsics
        keyframes.npz    stamps_ns, poses, covariances, body_t_camera [, gt_poses] [, loop_gt]
        images/000000.png  prepared keyframe images (RGB, lossless)

``key`` hashes the resolved source path and the parameters; the fingerprint is checked on every load,
so a changed bag (size or mtime) invalidates the entry and it is extracted again. Later stages may
add their own files inside an entry (e.g. ``features/<extractor>.npz``, see `KeyframeSequence.cache_path`);
they go away with the entry. Nothing is pickled: arrays are read with ``allow_pickle=False``.
The parameters come from `loopgnn_ros.data.sources.SourceSpec.cache_parameters`, and
`loopgnn_ros.data.sources.load_cached` reads an entry or extracts it on a miss.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.data.folders import read_rgb, write_rgb
from loopgnn_ros.data.sequence import KeyframeRecord, KeyframeSequence

__all__ = [
    "CACHE_FORMAT",
    "CACHE_VERSION",
    "LEGACY_PREPARED_SIZE",
    "CachedImages",
    "KeyframeCache",
    "default_cache_dir",
    "fingerprint",
]

_LOG = logging.getLogger(__name__)

CACHE_FORMAT = "loopgnn-keyframes"
CACHE_VERSION = 1
_META = "meta.json"
_ARRAYS = "keyframes.npz"
_IMAGES = "images"
#: the prepared size of every cache entry (and feature file) of a bag or keyframe folder made before the
#: size entered the key: other sizes are keyed by it, this one keeps the old keys
LEGACY_PREPARED_SIZE = (512, 512)


def default_cache_dir() -> Path:
    """Return the default cache of extracted keyframes and features of ``loopgnn evaluate`` and ``train``.

    ``$LOOPGNN_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/loopgnn_ros``, else ``~/.cache/loopgnn_ros``.
    """
    import os

    if os.environ.get("LOOPGNN_CACHE_DIR"):
        return Path(os.environ["LOOPGNN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path(os.environ.get("HOME", "~")).expanduser() / ".cache")
    return Path(base) / "loopgnn_ros"


def fingerprint(path: Path) -> dict[str, Any]:
    """Return the fingerprint of a file or folder: resolved path, total size, newest mtime, file count."""
    path = Path(path).resolve()
    if path.is_file():
        stat = path.stat()
        return {"path": str(path), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns, "files": 1}
    size, mtime, count = 0, 0, 0
    for item in sorted(path.rglob("*")):
        if item.is_file():
            stat = item.stat()
            size += stat.st_size
            mtime = max(mtime, stat.st_mtime_ns)
            count += 1
    return {"path": str(path), "size": size, "mtime_ns": mtime, "files": count}


@dataclass(frozen=True)
class CachedImages:
    """Image source reading the prepared PNGs of a cache entry."""

    folder: Path

    def __call__(self, index: int) -> npt.NDArray[np.uint8]:
        """Return the prepared image of keyframe ``index``."""
        return read_rgb(self.folder / f"{index:06d}.png")


def _safe_name(path: Path) -> str:
    stem = path.resolve().name or "source"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem)[:60]


class KeyframeCache:
    """Cache of prepared keyframes under ``root`` (see the module docstring)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def entry_path(self, source: Path, parameters: Mapping[str, Any]) -> Path:
        """Return the entry folder for ``source`` and its parameters (it may not exist yet)."""
        blob = json.dumps({"version": CACHE_VERSION, **parameters}, sort_keys=True).encode()
        key = hashlib.sha256(blob).hexdigest()[:16]
        return self.root / f"{_safe_name(Path(source))}-{key}"

    def load(self, source: Path, parameters: Mapping[str, Any]) -> KeyframeSequence | None:
        """Return the cached sequence, or None when absent, stale (source changed) or unreadable."""
        entry = self.entry_path(source, parameters)
        meta_path = entry / _META
        if not meta_path.is_file():
            _LOG.debug("cache miss for %s: no entry %s", source, entry)
            return None
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            _LOG.warning("cache entry %s unreadable (%s): extracting again", entry, exc)
            return None
        if meta.get("format") != CACHE_FORMAT or meta.get("version") != CACHE_VERSION:
            _LOG.info("cache entry %s has another format/version: extracting again", entry)
            return None
        if meta.get("fingerprint") != fingerprint(source):
            _LOG.info("cache entry %s is stale: %s changed since it was extracted", entry, source)
            return None
        if meta.get("parameters") != json.loads(json.dumps(dict(parameters))):
            _LOG.info("cache entry %s was made with other parameters: extracting again", entry)
            return None
        try:
            return self._read_entry(entry, meta)
        except (OSError, ValueError, KeyError) as exc:
            _LOG.warning("cache entry %s is damaged (%s): extracting again", entry, exc)
            return None

    def _read_entry(self, entry: Path, meta: Mapping[str, Any]) -> KeyframeSequence:
        with np.load(entry / _ARRAYS, allow_pickle=False) as arrays:
            stamps = arrays["stamps_ns"]
            poses = arrays["poses"]
            covs = arrays["covariances"]
            gt = arrays["gt_poses"] if "gt_poses" in arrays.files else None
            loops = arrays["loop_gt"] if "loop_gt" in arrays.files else None
            body_t_camera = arrays["body_t_camera"]
        count = int(meta["count"])
        if len(stamps) != count or len(list((entry / _IMAGES).glob("*.png"))) != count:
            raise ValueError(f"expected {count} keyframes and images")
        keyframes = [
            Keyframe(id=i, stamp_ns=int(s), pose=poses[i], covariance=covs[i]) for i, s in enumerate(stamps)
        ]
        return KeyframeSequence(
            name=str(meta["name"]),
            intrinsics=CameraIntrinsics(**meta["intrinsics"]),
            body_t_camera=body_t_camera,
            keyframes=keyframes,
            gt_poses=gt,
            loop_gt=loops,
            image_source=CachedImages(entry / _IMAGES),
            dataset=meta.get("dataset"),
            source=str(meta["fingerprint"]["path"]),
            cache_path=entry,
        )

    def store(
        self,
        source: Path,
        parameters: Mapping[str, Any],
        template: KeyframeSequence,
        records: Iterable[KeyframeRecord],
    ) -> KeyframeSequence:
        """Write an entry from streamed records and return the cached sequence.

        ``template`` gives the name, intrinsics, extrinsic, dataset and loop matrix; its keyframes
        and images are ignored (they come from ``records``).
        """
        entry = self.entry_path(source, parameters)
        stamp_before = fingerprint(source)
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = entry.with_name(f".{entry.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        (tmp / _IMAGES).mkdir(parents=True)
        keyframes: list[Keyframe] = []
        gts: list[npt.NDArray[np.float64] | None] = []
        try:
            for index, record in enumerate(records):
                write_rgb(tmp / _IMAGES / f"{index:06d}.png", record.image)
                keyframes.append(record.keyframe)
                gts.append(record.gt_pose)
            arrays: dict[str, np.ndarray] = {
                "stamps_ns": np.asarray([k.stamp_ns for k in keyframes], dtype=np.int64),
                "poses": np.asarray([k.pose for k in keyframes], dtype=np.float64).reshape(-1, 4, 4),
                "covariances": np.asarray([k.covariance for k in keyframes], dtype=np.float64).reshape(
                    -1, 6, 6
                ),
                "body_t_camera": np.asarray(template.body_t_camera, dtype=np.float64),
            }
            if keyframes and all(g is not None for g in gts):
                arrays["gt_poses"] = np.stack([np.asarray(g, dtype=np.float64) for g in gts])
            if template.loop_gt is not None:
                arrays["loop_gt"] = np.asarray(template.loop_gt, dtype=bool)
            np.savez(tmp / _ARRAYS, allow_pickle=False, **arrays)
            if fingerprint(source) != stamp_before:
                raise RuntimeError(f"{source} changed while it was being extracted: run again")
            meta = {
                "format": CACHE_FORMAT,
                "version": CACHE_VERSION,
                "name": template.name,
                "dataset": template.dataset,
                "count": len(keyframes),
                "intrinsics": asdict(template.intrinsics),
                "fingerprint": stamp_before,
                "parameters": dict(parameters),
                "extras": {},
            }
            (tmp / _META).write_text(json.dumps(meta, indent=2, sort_keys=True), encoding="utf-8")
            shutil.rmtree(entry, ignore_errors=True)
            tmp.rename(entry)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _LOG.info("cached %d keyframes of %s in %s", len(keyframes), source, entry)
        return self._read_entry(entry, meta)
