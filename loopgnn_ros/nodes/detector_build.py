"""Build the detector node's :class:`LoopDetector` from its parameters (ROS-free: testable without rclpy)."""

from __future__ import annotations

from pathlib import Path

from loopgnn_ros.core.detector import DetectorConfig, LoopDetector
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig

__all__ = ["build_detector"]


def build_detector(
    config: DetectorConfig, node_config: DetectorNodeConfig, intrinsics: CameraIntrinsics
) -> LoopDetector:
    """Load the extractor, vocabulary, scorer and map the parameters name and build the detector.

    Raises:
        FileNotFoundError: if the vocabulary file does not exist.
        loopgnn_ros.core.store.MapStoreError: if the map file is corrupt or from another setup, in use by
            another detector, or on a read-only or full file system.
    """
    from loopgnn_ros.core.features import create_extractor
    from loopgnn_ros.core.scoring import create_scorer
    from loopgnn_ros.core.store import MapStore
    from loopgnn_ros.core.vlad import VladVocabulary, shipped_vocabulary_path

    if node_config.num_threads > 0:
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(node_config.num_threads)
        threadpool_limits(node_config.num_threads)  # BLAS too: threaded small products crawl under load
    vocab_path = Path(node_config.vocabulary_path) if node_config.vocabulary_path else None
    vocab_path = vocab_path or shipped_vocabulary_path(config.extractor)
    if not vocab_path.is_file():
        raise FileNotFoundError(
            f"no VLAD vocabulary at {vocab_path}: fit one with `loopgnn fit-vocab` and set vocabulary_path"
        )
    vocabulary = VladVocabulary.load(vocab_path)
    extractor = create_extractor(
        config.extractor,
        max_keypoints=config.max_keypoints,
        device=node_config.device,
        backend=config.extractor_backend,
        num_threads=node_config.extractor_threads,
    )
    scorer = create_scorer(
        config.scorer, node_config.weights_path or None, node_config.device, config.scorer_backend
    )
    store = MapStore(
        node_config.map_path or None,
        cache_size=node_config.feature_cache_size,
        descriptor_dtype=node_config.map_descriptor_dtype,
        min_free_bytes=round(node_config.map_min_free_mb * 1e6),
        max_keypoints=node_config.map_max_keypoints,
    )
    return LoopDetector(config, intrinsics, extractor, vocabulary, scorer, store)
