"""Local feature extractors behind one protocol: ``create_extractor(name)``."""

from loopgnn_ros.core.features.base import (
    BACKENDS,
    EXTRACTOR_NAMES,
    METRICS,
    Extractor,
    ExtractorUnavailableError,
    available_extractors,
    check_backend,
    create_extractor,
    empty_features,
    extractor_metric,
)

__all__ = [
    "BACKENDS",
    "EXTRACTOR_NAMES",
    "METRICS",
    "Extractor",
    "ExtractorUnavailableError",
    "available_extractors",
    "check_backend",
    "create_extractor",
    "empty_features",
    "extractor_metric",
]
