"""Read any supported source into a `KeyframeSequence`: the dispatch above the readers and the cache.

`load_sequence` accepts a ROS 1 ``.bag``, a ROS 2 bag folder or its ``.mcap``/``.db3`` file, a raw NCLT
session folder, a keyframe folder in the released LoopGNN layout, or an image folder with a loop matrix, and
picks the reader (`loopgnn_ros.data.bags`, `loopgnn_ros.data.nclt_raw`, `loopgnn_ros.data.folders`).
With ``cache_dir`` the prepared keyframes are stored once (`loopgnn_ros.data.cache`) and read back on later
calls. How a source is read (dataset, loop matrix, keyframe spacing; an image folder's size and lens-rim
mask; a raw NCLT session's camera and date) travels as one `SourceSpec`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loopgnn_ros.data import folders, nclt_raw
from loopgnn_ros.data.bags import BagKeyframeReader, bag_topics, detect_dataset, load_bag_sequence
from loopgnn_ros.data.cache import LEGACY_PREPARED_SIZE, KeyframeCache, fingerprint
from loopgnn_ros.data.datasets import DatasetConfig, load_dataset_config
from loopgnn_ros.data.preparation import ImageSize
from loopgnn_ros.data.sequence import KeyframeRecord, KeyframeSequence

__all__ = [
    "BAG_SUFFIXES",
    "SourceSpec",
    "is_bag",
    "load_cached",
    "load_sequence",
    "read_source",
    "stream_source",
]

_LOG = logging.getLogger(__name__)
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass(frozen=True)
class SourceSpec:
    """How to read a source.

    Attributes:
        dataset: dataset config name or YAML path; detected from the topics or file names if None.
        loop_gt: loop ground-truth matrix of an image folder.
        keyframe_distance_m: keyframe spacing for bags (default: the dataset config's).
        image_size: size an image folder is prepared at; None = long side 512 px, aspect kept (with a
            dataset: its size). Bags and keyframe folders always take their dataset's size.
        rim_mask: ``auto`` or ``off``: fill an image folder's dark lens border (None = ``auto``).
        camera: Ladybug3 camera of a raw NCLT session (None = 5).
        date: date of a raw NCLT session folder holding several (None = its only one).
    """

    dataset: str | None = None
    loop_gt: Path | None = None
    keyframe_distance_m: float | None = None
    image_size: ImageSize | None = None
    rim_mask: str | None = None
    camera: int | None = None
    date: str | None = None

    def cache_parameters(
        self, source: Path, prepared: tuple[int, int] = LEGACY_PREPARED_SIZE
    ) -> dict[str, Any]:
        """Return the parameters that select a keyframe-cache entry for ``source``.

        An image folder's entry also records its preparation (size, rim mask), so entries made before
        image folders kept their aspect ratio are not reused. Other sources record the ``prepared``
        ``(width, height)`` of their images unless it is `LEGACY_PREPARED_SIZE`, so the entries made
        before (all at that size) keep their key and an entry at another size is never taken for one.
        """
        distance = self.keyframe_distance_m
        params: dict[str, Any] = {
            "source": str(Path(source).resolve()),
            "dataset": self.dataset,
            "keyframe_distance_m": None if distance is None else float(distance),
            "loop_gt": None if self.loop_gt is None else fingerprint(self.loop_gt),
        }
        if nclt_raw.is_nclt_session(Path(source)):
            params["nclt"] = {"camera": self.camera, "date": self.date}
        elif _is_image_folder(Path(source)):
            size = "default" if self.image_size is None else str(self.image_size)
            params["image_folder"] = {"image_size": size, "rim_mask": self.rim_mask or "auto"}
            return params
        if tuple(prepared) != LEGACY_PREPARED_SIZE:
            params["prepared_size"] = [int(prepared[0]), int(prepared[1])]
        return params


def _is_image_folder(path: Path) -> bool:
    return (
        path.is_dir()
        and not is_bag(path)
        and not folders.is_keyframe_folder(path)
        and not nclt_raw.is_nclt_session(path)
    )


def is_bag(path: Path) -> bool:
    """Return True if ``path`` looks like a ROS 1 or ROS 2 bag."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in BAG_SUFFIXES


def load_sequence(
    path: Path,
    spec: SourceSpec | None = None,
    *,
    cache_dir: Path | None = None,
    progress: bool = False,
) -> KeyframeSequence:
    """Load the keyframes of a bag, a keyframe folder or an image folder.

    Args:
        path: ROS 1 ``.bag``, ROS 2 bag folder / ``.mcap`` / ``.db3``, keyframe folder or image folder.
        spec: how to read it (dataset, loop matrix, keyframe spacing); all detected or defaulted if None.
        cache_dir: store prepared keyframes here and reuse them while the source is unchanged.
        progress: show a progress bar while reading a bag.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the source cannot be read (missing topics, bad folder layout, ...).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path} does not exist: expected a bag, a keyframe folder or an image folder"
        )
    if cache_dir is not None:
        return load_cached(KeyframeCache(cache_dir), path, spec, progress=progress)
    return read_source(path, spec, progress=progress)


def read_source(path: Path, spec: SourceSpec | None = None, *, progress: bool = False) -> KeyframeSequence:
    """Read a source without any cache (see `load_sequence`); bag images are held in memory."""
    spec = spec or SourceSpec()
    path = Path(path)
    if not _is_image_folder(path) and (spec.image_size is not None or spec.rim_mask is not None):
        raise ValueError(
            f"{path}: the image size and the rim mask apply to image folders only (bags and keyframe "
            "folders are prepared at their dataset's size)"
        )
    if is_bag(path):
        return load_bag_sequence(
            path, dataset=spec.dataset, keyframe_distance_m=spec.keyframe_distance_m, progress=progress
        )
    if not path.is_dir():
        raise ValueError(
            f"{path}: not a bag ({', '.join(BAG_SUFFIXES)} or a folder with metadata.yaml) or a folder"
        )
    if nclt_raw.is_nclt_session(path):
        return _nclt_session(path, spec).sequence()
    if folders.is_keyframe_folder(path):
        return folders.load_keyframe_folder(path, dataset=spec.dataset)
    return folders.load_image_folder(
        path,
        loop_gt=spec.loop_gt,
        dataset=spec.dataset,
        image_size=spec.image_size,
        rim_mask=spec.rim_mask or "auto",
    )


def load_cached(
    cache: KeyframeCache, source: Path, spec: SourceSpec | None = None, *, progress: bool = False
) -> KeyframeSequence:
    """Return the cached keyframes of ``source``, extracting them into ``cache`` first on a miss."""
    spec = spec or SourceSpec()
    source = Path(source)
    size = LEGACY_PREPARED_SIZE if _is_image_folder(source) else _dataset_of(source, spec).prepared_size
    params = spec.cache_parameters(source, size)
    cached = cache.load(source, params)
    if cached is not None:
        _LOG.info("cache hit: %d keyframes of %s from %s", len(cached), source, cached.cache_path)
        return cached
    template, records = stream_source(source, spec=spec, progress=progress)
    return cache.store(source, params, template, records)


def _dataset_of(source: Path, spec: SourceSpec) -> DatasetConfig:
    """Return the dataset config a bag, keyframe folder or raw NCLT session is read with."""
    if spec.dataset is not None:
        return load_dataset_config(spec.dataset)
    if is_bag(source):
        return detect_dataset(bag_topics(source))
    if nclt_raw.is_nclt_session(source):
        return load_dataset_config(nclt_raw.DEFAULT_DATASET)
    return load_dataset_config(folders.detect_keyframe_dataset(source))


def stream_source(
    source: Path, *, spec: SourceSpec | None = None, progress: bool = False
) -> tuple[KeyframeSequence, Iterator[KeyframeRecord]]:
    """Return a source's template (name, intrinsics, extrinsic, dataset, loop matrix) and its keyframes.

    A bag is streamed frame by frame (its template holds no keyframes); a folder is read first.
    """
    spec = spec or SourceSpec()
    if is_bag(source):
        reader = BagKeyframeReader(source, dataset=spec.dataset, keyframe_distance_m=spec.keyframe_distance_m)
        return reader.template(), reader.records(progress=progress)
    if nclt_raw.is_nclt_session(source):
        session = _nclt_session(source, spec)
        return session.template(), session.records()
    sequence = read_source(source, spec)
    gt = sequence.gt_poses
    records = (
        KeyframeRecord(k, sequence.image(i), None if gt is None else gt[i])
        for i, k in enumerate(sequence.keyframes)
    )
    return sequence, records


def _nclt_session(path: Path, spec: SourceSpec) -> nclt_raw.NcltSession:
    return nclt_raw.NcltSession(
        path,
        camera=spec.camera,
        date=spec.date,
        dataset=spec.dataset,
        keyframe_distance_m=spec.keyframe_distance_m,
    )
