"""The benchmark's maps: rendered source frames and map stores of augmented entries.

See :mod:`loopgnn_ros.learn.bench` for how the maps are built and used.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.detector import vocabulary_sha
from loopgnn_ros.core.scoring import CliqueScorer
from loopgnn_ros.core.store import MapMetadata, MapStore
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.core.vlad import VladVocabulary

if TYPE_CHECKING:
    from loopgnn_ros.learn.bench.config import BenchConfig

__all__ = ["MAP_START_NS", "SourceFrames", "augment_features", "build_map", "render_source", "scaled_dataset"]

#: stamp of map entry 0 (entries are 0.1 s apart)
MAP_START_NS = 1_000_000_000_000_000_000


@dataclass
class SourceFrames:
    """Rendered base and query frames with their features."""

    intrinsics: CameraIntrinsics
    base_features: list[Features]
    base_poses: list[npt.NDArray[np.float64]]
    query_images: list[npt.NDArray[np.uint8]]
    query_poses: list[npt.NDArray[np.float64]]
    extract_ms: list[float] = field(default_factory=list)
    render_s: float = 0.0
    live_frames: list[Any] = field(default_factory=list)
    dataset: Any = None


def scaled_dataset(scale: float) -> Any:
    """Return the TD2 dataset config with its raw image size (and intrinsics, hood rows) scaled."""
    from loopgnn_ros.data.datasets import load_dataset_config

    config = load_dataset_config("td2")
    width, height = round(config.width * scale), round(config.height * scale)
    return dataclasses.replace(
        config,
        width=width,
        height=height,
        valid_rows=round(config.valid_rows * height / config.height),
        intrinsics=config.intrinsics.scaled(width, height),
    )


def render_source(config: BenchConfig, extractor: Any, *, live_frames: int = 0) -> SourceFrames:
    """Render the base and query frames of a synthetic drive and extract the base frames' features.

    Base frames are spread over the first 2/3 of the drive, queries over its last third (a revisit),
    and ``live_frames`` consecutive frames (for the live replay bag) are kept from its start.
    """
    from tqdm import tqdm

    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.data.synth import make_sequence

    dataset = scaled_dataset(config.render_scale)
    # about three laps of the 160 m figure-8 at 0.3 m per frame
    n_frames = max(1600, 3 * (config.base_frames + config.queries))
    sequence = make_sequence(dataset, seed=config.seed, n_frames=n_frames, split="test")
    split = (2 * n_frames) // 3
    base_idx = np.linspace(0, split - 1, config.base_frames).round().astype(int)
    query_idx = np.linspace(split, n_frames - 1, config.queries).round().astype(int)
    prepared = dataset.prepared_intrinsics

    def prepare(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        return prepare_image(image, dataset.prepare_width, dataset.prepare_height, dataset.valid_rows)

    started = time.perf_counter()
    source = SourceFrames(prepared, [], [], [], [], dataset=dataset)
    for i in tqdm(base_idx, desc="bench: base frames", unit="frame", disable=not config.progress):
        frame = sequence.frame(int(i))
        tic = time.perf_counter()
        source.base_features.append(extractor.extract(prepare(frame.image)))
        source.extract_ms.append((time.perf_counter() - tic) * 1e3)
        source.base_poses.append(frame.odom_pose)
    for i in tqdm(query_idx, desc="bench: query frames", unit="frame", disable=not config.progress):
        frame = sequence.frame(int(i))
        source.query_images.append(prepare(frame.image))
        source.query_poses.append(frame.odom_pose)
    source.live_frames = [sequence.frame(i) for i in range(min(live_frames, n_frames))]
    source.render_s = time.perf_counter() - started
    return source


def augment_features(
    features: Features,
    rng: np.random.Generator,
    *,
    keep_fraction: tuple[float, float] = (0.4, 0.8),
    keypoint_jitter_px: float = 0.5,
    descriptor_noise: float = 0.05,
    max_keypoints: int | None = None,
) -> Features:
    """Return a perturbed copy of a feature set: a random keypoint subset, jittered, noisy descriptors."""
    n = len(features)
    keep = max(1, round(n * rng.uniform(*keep_fraction))) if n else 0
    if max_keypoints is not None:
        keep = min(keep, max_keypoints)
    rows = np.sort(rng.permutation(n)[:keep]) if n else np.zeros(0, np.int64)
    jitter = keypoint_jitter_px * rng.standard_normal((keep, 2), dtype=np.float32)
    keypoints = features.keypoints[rows] + jitter
    width, height = features.image_size
    keypoints = np.clip(keypoints, 0.0, [width - 1.0, height - 1.0]).astype(np.float32)
    descriptors: npt.NDArray[Any] = features.descriptors[rows]
    if descriptors.dtype != np.uint8:
        noisy = descriptors + descriptor_noise * rng.standard_normal(descriptors.shape, dtype=np.float32)
        norms = np.sqrt(np.einsum("ij,ij->i", noisy, noisy))[:, None]
        descriptors = (noisy / np.maximum(norms, 1e-12)).astype(np.float32)
    return Features(keypoints, descriptors, features.scores[rows].astype(np.float32), features.image_size)


def _embed_batch(scorer: CliqueScorer, sets: Sequence[Features]) -> list[npt.NDArray[np.float32] | None]:
    if not scorer.needs_embedding:
        return [None] * len(sets)
    batch = getattr(scorer, "embed_descriptors", None)
    if batch is not None:
        out = batch([np.asarray(f.descriptors) for f in sets])
        return [np.asarray(row, dtype=np.float32) for row in out]
    return [scorer.embed(f) for f in sets]


def build_map(  # noqa: PLR0917 - the map's inputs
    path: Path | None,
    n_keyframes: int,
    source: SourceFrames,
    vocabulary: VladVocabulary,
    scorer: CliqueScorer,
    config: BenchConfig,
    *,
    batch: int = 32,
) -> MapStore:
    """Write ``n_keyframes`` augmented entries into a new map store and return it (open).

    Every entry's VLAD descriptor is encoded from its own augmentation of a base frame (a random keypoint
    subset, jittered, with descriptor noise), so two entries of one place differ as two views' feature sets
    do. The first ``pool_size`` entries also store those features and their own embedding; later ones reuse
    a pooled entry of the same base frame's stored features and embedding, which keeps very large maps quick
    to build (no network pass, one feature blob per pooled entry).
    """
    from tqdm import tqdm

    rng = np.random.default_rng(config.seed + n_keyframes)
    meta = MapMetadata(config.extractor, vocabulary_sha(vocabulary), int(vocabulary.centers.shape[1]))
    store = MapStore(path, meta, cache_size=0, descriptor_dtype=config.descriptor_dtype)
    light = n_keyframes > config.full_features_max
    n_base = len(source.base_features)
    pool: list[tuple[int, Features, npt.NDArray[np.float32], npt.NDArray[np.float32] | None]] = []
    bar = tqdm(total=n_keyframes, desc=f"bench: map {n_keyframes}", unit="kf", disable=not config.progress)
    for start in range(0, n_keyframes, batch):
        ids = range(start, min(start + batch, n_keyframes))
        rows: list[tuple[int, Features, npt.NDArray[np.float32], npt.NDArray[np.float32] | None]] = []
        if start < config.pool_size:
            bases = [int(rng.integers(n_base)) for _ in ids]
            full = [
                augment_features(
                    source.base_features[b],
                    rng,
                    keep_fraction=config.keep_fraction,
                    keypoint_jitter_px=config.keypoint_jitter_px,
                    descriptor_noise=config.descriptor_noise,
                )
                for b in bases
            ]
            embeddings = _embed_batch(scorer, full)
            for b, feats, emb in zip(bases, full, embeddings, strict=True):
                vlad = vocabulary.encode(feats.descriptors).astype(np.float32)
                keep = slice(0, config.light_keypoints if light else len(feats))
                stored = Features(
                    feats.keypoints[keep], feats.descriptors[keep], feats.scores[keep], feats.image_size
                )
                rows.append((b, stored, vlad, emb))
            pool.extend(rows)
        else:
            for _ in ids:
                b, feats, _, emb = pool[int(rng.integers(len(pool)))]
                view = augment_features(
                    source.base_features[b],
                    rng,
                    keep_fraction=config.keep_fraction,
                    keypoint_jitter_px=config.keypoint_jitter_px,
                    descriptor_noise=config.descriptor_noise,
                )
                rows.append((b, feats, vocabulary.encode(view.descriptors).astype(np.float32), emb))
        for kf_id, (b, feats, vlad, emb) in zip(ids, rows, strict=True):
            keyframe = Keyframe(kf_id, MAP_START_NS + kf_id * 100_000_000, source.base_poses[b])
            store.add(keyframe, feats, vlad, emb)
        bar.update(len(ids))
    bar.close()
    store.flush()
    return store
