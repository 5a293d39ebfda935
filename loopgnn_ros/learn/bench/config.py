"""What the benchmark measures and how: `BenchConfig` (see :mod:`loopgnn_ros.learn.bench`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.features.base import BACKENDS, check_backend
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.store import DESCRIPTOR_DTYPES
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig

__all__ = ["BenchConfig"]


@dataclass(frozen=True)
class BenchConfig:
    """What to benchmark and how.

    Attributes:
        sizes: map sizes (keyframes) at which latency is measured.
        extractor: local feature extractor.
        extractor_backend: the detector's ``extractor_backend`` (XFeat's network runtime); the results
            name the one that ran (``extractor_backend`` in the JSON).
        max_keypoints: keypoints per image.
        scorer: clique scorer (``loopgnn`` uses the shipped checkpoint, else a randomly initialised
            network of the same architecture: the same cost, meaningless scores).
        scorer_backend: the detector's ``scorer_backend`` (the clique network's runtime; the results name
            the one that ran, ``scorer_backend`` in the JSON).
        base_frames: distinct rendered frames the map entries are derived from.
        queries: query keyframes processed per map size.
        seed: seed of the synthetic drive and the augmentation.
        render_scale: raw render size as a fraction of TD2's 1024x544 (the pipeline always extracts
            from the prepared 512x512 image; this only speeds up rendering).
        keep_fraction: range of the fraction of keypoints an entry keeps.
        keypoint_jitter_px: standard deviation of the keypoint jitter.
        descriptor_noise: standard deviation of the descriptor noise (before re-normalising).
        full_features_max: maps up to this size store full feature sets; larger ones light ones.
        light_keypoints: keypoints stored per entry of a light map.
        pool_size: entries that store their own augmented features and embedding; later ones reuse a
            pooled entry's (their VLAD descriptor is still encoded from their own augmentation).
        exact_retrieval_queries: extra retrieval-only queries timed per size (the search, then exact raw).
        search: the detector's ``retrieval.search`` (``exact`` raw brute force or a faiss kind in the
            shipped vocabulary's PCA space); retrieval alone is also timed with the exact raw search and
            the recall of its top-K reported.
        rerank: the detector's ``retrieval.rerank``.
        raw_dtype: the detector's ``retrieval.raw_dtype``.
        pca_dim: the detector's ``retrieval.pca_dim``.
        sequence_depth: the detector's ``sequence.depth`` (following confirmed loops; 0 = off).
        verification_threads: the detector's ``verification_threads``.
        descriptor_dtype: precision of the map's local descriptors (the node's default: float32).
        num_threads: torch and BLAS threads (0 = library defaults).
        extractor_threads: ONNX Runtime threads of XFeat's network (the node's ``extractor_threads``).
        workdir: where map files go (a temporary folder when None); removed unless ``keep_maps``.
        keep_maps: keep the map files.
        progress: show progress bars.
    """

    sizes: tuple[int, ...] = (1000, 10000, 50000)
    extractor: str = "xfeat"
    extractor_backend: str = "auto"
    max_keypoints: int = 2048
    scorer: str = "loopgnn"
    scorer_backend: str = "auto"
    base_frames: int = 120
    queries: int = 30
    seed: int = 0
    render_scale: float = 0.5
    keep_fraction: tuple[float, float] = (0.4, 0.8)
    keypoint_jitter_px: float = 0.5
    descriptor_noise: float = 0.05
    full_features_max: int = 10000
    light_keypoints: int = 128
    pool_size: int = 4000
    exact_retrieval_queries: int = 50
    search: str = RetrievalConfig().search
    rerank: int = RetrievalConfig().rerank
    raw_dtype: str = RetrievalConfig().raw_dtype
    pca_dim: int = RetrievalConfig().pca_dim
    sequence_depth: int = SequenceGuideConfig().depth
    verification_threads: int = DetectorConfig().verification_threads
    descriptor_dtype: str = DetectorNodeConfig().map_descriptor_dtype
    num_threads: int = 1
    extractor_threads: int = DetectorNodeConfig().extractor_threads
    workdir: Path | None = None
    keep_maps: bool = False
    progress: bool = True

    @property
    def retrieval(self) -> RetrievalConfig:
        """Return the detector's retrieval settings these name."""
        return RetrievalConfig(
            search=self.search, rerank=self.rerank, raw_dtype=self.raw_dtype, pca_dim=self.pca_dim
        )

    def __post_init__(self) -> None:
        if not self.sizes or min(self.sizes) < 1:
            raise ValueError(f"sizes must be positive map sizes, got {self.sizes}")
        if self.base_frames < 2 or self.queries < 1:
            raise ValueError("need at least 2 base frames and 1 query")
        if self.sequence_depth < 0:
            raise ValueError(f"sequence_depth must be >= 0, got {self.sequence_depth}")
        if self.verification_threads < 1:
            raise ValueError(f"verification_threads must be >= 1, got {self.verification_threads}")
        if self.descriptor_dtype not in DESCRIPTOR_DTYPES:
            raise ValueError(
                f"descriptor_dtype must be one of {DESCRIPTOR_DTYPES}, got {self.descriptor_dtype}"
            )
        check_backend(self.extractor, self.extractor_backend)
        if self.scorer_backend not in BACKENDS:
            raise ValueError(f"scorer_backend must be one of {BACKENDS}, got {self.scorer_backend!r}")
        self.retrieval  # noqa: B018 - checks them
        lo, hi = self.keep_fraction
        if not 0.0 < lo <= hi <= 1.0:
            raise ValueError(f"keep_fraction must satisfy 0 < low <= high <= 1, got {self.keep_fraction}")
        if not 0.1 <= self.render_scale <= 1.0:
            raise ValueError(f"render_scale must be in [0.1, 1], got {self.render_scale}")
