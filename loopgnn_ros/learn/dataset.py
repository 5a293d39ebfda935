"""Training data: per-keyframe descriptors cached per sequence, and labelled retrieval cliques.

Extraction (XFeat on every keyframe) is the expensive part, so it runs once per sequence and is cached
as a pickle-free ``.npz``; VLAD descriptors are recomputed from the cached descriptors with whatever
vocabulary is in use. Sequences that share a ``world`` share a ground-truth frame, so the pool of all
keyframes of one world yields intra- and inter-sequence loops.
"""

from __future__ import annotations

import importlib
import logging
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.clique import Clique, retrieval_cliques
from loopgnn_ros.core.features import Extractor
from loopgnn_ros.core.index import DEFAULT_RETRIEVAL, RetrievalConfig
from loopgnn_ros.core.vlad import VladVocabulary
from loopgnn_ros.learn.vocabulary import vocabulary_key

if TYPE_CHECKING:
    from loopgnn_ros.data.sources import SourceSpec

__all__ = [
    "CliquePool",
    "DescriptorCache",
    "build_pools",
    "extract_cache",
    "sequence_cache",
    "synthetic_cache",
]

_LOG = logging.getLogger(__name__)
_MAGIC = "loopgnn-keyframe-cache"
_VERSION = 1

F32 = npt.NDArray[np.float32]


def _binary_extractor(name: str) -> bool:
    """Return whether extractor ``name`` gives packed binary descriptors (ORB); unknown names are float."""
    from loopgnn_ros.core.features import extractor_metric

    try:
        return extractor_metric(name) == "hamming"
    except ValueError:
        return False


@dataclass
class DescriptorCache:
    """Local descriptors and ground truth of one sequence's keyframes.

    Attributes:
        name: sequence name.
        world: sequences with the same world share one ground-truth frame.
        extractor: name of the extractor that produced the descriptors.
        descriptors: ``[N x P x D]`` float16, zero padded beyond ``counts``.
        counts: ``[N]`` number of descriptors of each keyframe.
        stamps_ns: ``[N]`` keyframe stamps.
        gt_poses: ``[N x 4 x 4]`` ``T_world_body`` or None.
        loop_gt: ``[N x N]`` given loop matrix (image folders) or None.
        vlad: ``[N x V]`` VLAD descriptors (set by :meth:`encode`; not cached).
        vlad_key: digest of the vocabulary ``vlad`` was encoded with (:func:`vocabulary_key`).
    """

    name: str
    world: str
    extractor: str
    descriptors: npt.NDArray[np.float16]
    counts: npt.NDArray[np.int64]
    stamps_ns: npt.NDArray[np.int64]
    gt_poses: npt.NDArray[np.float64] | None = None
    loop_gt: npt.NDArray[np.bool_] | None = None
    vlad: F32 | None = field(default=None, repr=False)
    vlad_key: str = field(default="", repr=False)

    def __len__(self) -> int:
        """Return the number of keyframes."""
        return int(self.counts.shape[0])

    def descriptor_set(self, i: int) -> npt.NDArray[np.float32] | npt.NDArray[np.uint8]:
        """Return keyframe ``i``'s ``[n x D]`` descriptors: float32, or packed uint8 bytes for ORB."""
        rows = self.descriptors[i, : self.counts[i]]
        return rows.astype(np.uint8) if _binary_extractor(self.extractor) else rows.astype(np.float32)

    def encode(self, vocabulary: VladVocabulary) -> F32:
        """Return the keyframes' VLAD descriptors with ``vocabulary`` (kept while it stays the same)."""
        key = vocabulary_key(vocabulary)
        if self.vlad is None or self.vlad_key != key:
            self.vlad = vocabulary.encode_batch([self.descriptor_set(i) for i in range(len(self))])
            self.vlad_key = key
        return self.vlad

    def labels(self) -> npt.NDArray[np.bool_]:
        """Return the ``[N x N]`` ground-truth loop matrix (given, or from the ground-truth poses).

        Raises:
            ValueError: if the sequence has neither.
        """
        if self.loop_gt is not None:
            return self.loop_gt
        if self.gt_poses is None:
            raise ValueError(
                f"sequence {self.name} has no ground truth: training needs poses or a loop matrix"
            )
        from loopgnn_ros.data.labels import loop_label_matrix

        return loop_label_matrix(self.gt_poses)

    def save(self, path: Path) -> None:
        """Write the cache to ``path`` (``.npz``, no pickle)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "magic": np.array(_MAGIC),
            "version": np.array(_VERSION),
            "name": np.array(self.name),
            "world": np.array(self.world),
            "extractor": np.array(self.extractor),
            "descriptors": self.descriptors,
            "counts": self.counts,
            "stamps_ns": self.stamps_ns,
        }
        if self.gt_poses is not None:
            arrays["gt_poses"] = self.gt_poses
        if self.loop_gt is not None:
            arrays["loop_gt"] = self.loop_gt
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("wb") as stream:
            np.savez(stream, **arrays)  # type: ignore[arg-type]
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> DescriptorCache:
        """Read a cache written by :meth:`save`.

        Raises:
            ValueError: if the file is truncated or not a keyframe cache (delete it to re-extract).
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                if (
                    "magic" not in data.files
                    or str(data["magic"]) != _MAGIC
                    or int(data["version"]) != _VERSION
                ):
                    raise ValueError(f"{path} is not a loopgnn keyframe cache (version {_VERSION})")
                return cls(
                    name=str(data["name"]),
                    world=str(data["world"]),
                    extractor=str(data["extractor"]),
                    descriptors=data["descriptors"],
                    counts=data["counts"].astype(np.int64),
                    stamps_ns=data["stamps_ns"].astype(np.int64),
                    gt_poses=data["gt_poses"] if "gt_poses" in data.files else None,
                    loop_gt=data["loop_gt"].astype(bool) if "loop_gt" in data.files else None,
                )
        except (OSError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"keyframe cache {path} is unreadable ({exc}): delete it to re-extract") from exc


def extract_cache(
    name: str,
    world: str,
    keyframes: Iterable[tuple[int, np.ndarray, np.ndarray | None]],
    extractor: Extractor,
    *,
    loop_gt: np.ndarray | None = None,
    total: int | None = None,
) -> DescriptorCache:
    """Extract descriptors of prepared keyframe images.

    Args:
        name: sequence name.
        world: ground-truth frame shared with other sequences of the same world.
        keyframes: ``(stamp_ns, prepared uint8 RGB image, T_world_body or None)`` in time order.
        extractor: the local feature extractor.
        loop_gt: optional given ``[N x N]`` loop matrix.
        total: number of keyframes, for the progress bar.
    """
    from tqdm import tqdm

    descs, stamps, poses = [], [], []
    for stamp, image, pose in tqdm(keyframes, total=total, desc=f"extract {name}", unit="kf", leave=False):
        descs.append(np.asarray(extractor.extract(image).descriptors))
        stamps.append(int(stamp))
        poses.append(pose)
    dim = extractor.descriptor_dim if not descs or descs[0].ndim != 2 else int(descs[0].shape[1])
    width = max([1, *(int(d.shape[0]) for d in descs)])
    packed = np.zeros((len(descs), width, dim), dtype=np.float16)
    counts = np.zeros(len(descs), dtype=np.int64)
    for i, d in enumerate(descs):
        packed[i, : d.shape[0]] = d
        counts[i] = d.shape[0]
    gt = None if not poses or any(p is None for p in poses) else np.stack(poses).astype(np.float64)
    return DescriptorCache(
        name=name,
        world=world,
        extractor=extractor.name,
        descriptors=packed,
        counts=counts,
        stamps_ns=np.asarray(stamps, dtype=np.int64),
        gt_poses=gt,
        loop_gt=loop_gt,
    )


def synthetic_keyframes(
    dataset: str,
    seed: int,
    split: str,
    n_frames: int,
    keyframe_distance_m: float | None,
    *,
    aliasing: str | None = None,
) -> tuple[int, Iterator[tuple[int, np.ndarray, np.ndarray | None]]]:
    """Select keyframes on the odometry poses, then render only those; return (count, iterator)."""
    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.core.keyframes import KeyframeSelector

    make_sequence = importlib.import_module("loopgnn_ros.data.synth").make_sequence
    sequence = make_sequence(dataset, seed=seed, n_frames=n_frames, split=split, aliasing=aliasing)
    config = sequence.dataset
    selector = KeyframeSelector(keyframe_distance_m or config.keyframe_distance_m)
    stamps, odom = sequence.stamps_ns, sequence.odom_poses
    chosen = [i for i in range(n_frames) if selector.offer(int(stamps[i]), odom[i])]

    def generate() -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
        for i in chosen:
            frame = sequence.frame(i)
            image = prepare_image(frame.image, config.prepare_width, config.prepare_height, config.valid_rows)
            yield frame.stamp_ns, image, frame.gt_pose

    return len(chosen), generate()


def synthetic_cache(
    dataset: str,
    seed: int,
    split: str,
    n_frames: int,
    extractor: Extractor,
    *,
    world: str | None = None,
    cache_dir: Path | None = None,
    keyframe_distance_m: float | None = None,
    aliasing: str | None = None,
) -> DescriptorCache:
    """Return the keyframe cache of a synthetic sequence, extracting it on first use.

    Keyframes are selected on the odometry poses (as online) every ``keyframe_distance_m`` (default:
    the dataset's) and labelled on the ground-truth poses. Each seed of a split is its own world, at
    replica ``aliasing`` level (default: the split's).
    """
    from loopgnn_ros.data.synth.generator import default_aliasing

    spacing = "" if keyframe_distance_m is None else f"-{keyframe_distance_m:g}m"
    level = default_aliasing(dataset, split) if aliasing is None else aliasing
    suffix = "" if level == "none" else f"-{level}"
    name = f"synth-{dataset}-{split}-{seed}-{n_frames}{spacing}{suffix}"
    path = None if cache_dir is None else Path(cache_dir) / f"{name}-{extractor.name}.npz"
    if path is not None and path.is_file():
        _LOG.info("using cached keyframes %s", path)
        cache = DescriptorCache.load(path)
    else:
        total, keyframes = synthetic_keyframes(
            dataset, seed, split, n_frames, keyframe_distance_m, aliasing=level
        )
        cache = extract_cache(name, world or name, keyframes, extractor, total=total)
        if path is not None:
            cache.save(path)
    if world is not None:
        cache.world = world
    return cache


def sequence_cache(
    path: Path,
    extractor: Extractor,
    spec: SourceSpec | None = None,
    *,
    world: str | None = None,
    cache_dir: Path | None = None,
) -> DescriptorCache:
    """Return the keyframe cache of a bag, keyframe folder or image folder (``load_sequence`` input)."""
    from loopgnn_ros.data.sources import load_sequence

    path = Path(path)
    name = path.stem if path.is_file() else path.name
    cached = None if cache_dir is None else Path(cache_dir) / f"{name}-{extractor.name}.npz"
    if cached is not None and cached.is_file():
        cache = DescriptorCache.load(cached)
    else:
        seq = load_sequence(path, spec, cache_dir=cache_dir)
        gt = seq.gt_poses
        frames = (
            (kf.stamp_ns, seq.image(i), None if gt is None else gt[i]) for i, kf in enumerate(seq.keyframes)
        )
        cache = extract_cache(
            seq.name, world or seq.name, frames, extractor, loop_gt=seq.loop_gt, total=len(seq)
        )
        if cached is not None:
            cache.save(cached)
    if world is not None:
        cache.world = world
    return cache


@dataclass
class CliquePool:
    """The keyframes of one world (one or more sequences) and their labelled cliques.

    Attributes:
        caches: the sequences of the pool.
        offsets: ``[S + 1]`` start of each sequence in the pool's keyframe numbering.
        labels: ``[N x N]`` ground-truth loops over the whole pool.
        cliques: cliques whose node indices number the pool's keyframes.
        vocabulary_key: digest of the vocabulary its similarities come from (:func:`vocabulary_key`).
    """

    caches: list[DescriptorCache]
    offsets: npt.NDArray[np.int64]
    labels: npt.NDArray[np.bool_]
    cliques: list[Clique]
    vocabulary_key: str = ""

    def locate(self, node: int) -> tuple[DescriptorCache, int]:
        """Return the sequence and local index of pool keyframe ``node``."""
        s = int(np.searchsorted(self.offsets, node, side="right") - 1)
        return self.caches[s], node - int(self.offsets[s])

    def descriptor_set(self, node: int) -> npt.NDArray[np.float32] | npt.NDArray[np.uint8]:
        """Return the descriptors of pool keyframe ``node`` (packed uint8 bytes for ORB)."""
        cache, i = self.locate(node)
        return cache.descriptor_set(i)


def _pool_labels(caches: Sequence[DescriptorCache]) -> npt.NDArray[np.bool_]:
    if len(caches) == 1:
        return caches[0].labels()
    if any(c.gt_poses is None for c in caches):
        raise ValueError(
            "inter-sequence labels need ground-truth poses in a shared world frame for every sequence"
        )
    from loopgnn_ros.data.labels import loop_label_matrix

    return loop_label_matrix(np.concatenate([c.gt_poses for c in caches if c.gt_poses is not None]))


def build_pools(
    caches: Sequence[DescriptorCache],
    vocabulary: VladVocabulary,
    *,
    retrieval: RetrievalConfig = DEFAULT_RETRIEVAL,
    inter_sequence: bool = True,
    vocabulary_of: Callable[[Sequence[DescriptorCache]], VladVocabulary] | None = None,
) -> list[CliquePool]:
    """Group sequences by world and build one labelled retrieval clique per keyframe.

    With ``inter_sequence`` the candidates of a query come from every sequence of its world (the
    paper's training protocol); without, only from its own sequence (the test protocol). Retrieval and
    edge similarities use ``vocabulary``, or ``vocabulary_of(pool's sequences)`` per pool when given
    (e.g. :class:`~loopgnn_ros.learn.vocabulary.OwnVocabularies`: each pool's own).
    """
    worlds: dict[str, list[DescriptorCache]] = {}
    for cache in caches:
        worlds.setdefault(cache.world if inter_sequence else f"{cache.world}/{cache.name}", []).append(cache)
    pools = []
    for members in worlds.values():
        vocab = vocabulary if vocabulary_of is None else vocabulary_of(members)
        vlad = np.concatenate([c.encode(vocab) for c in members])
        sizes = [len(c) for c in members]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        seq_ids = np.repeat(np.arange(len(members)), sizes)
        labels = _pool_labels(members)
        cliques = retrieval_cliques(
            vlad,
            retrieval,
            sequence_ids=seq_ids,
            stamps_ns=np.concatenate([c.stamps_ns for c in members]),
            inter_sequence=inter_sequence,
            labels=labels,
        )
        pools.append(CliquePool(list(members), offsets, labels, cliques, vocabulary_key(vocab)))
    return pools
