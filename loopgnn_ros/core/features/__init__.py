"""Local feature extractors behind one protocol: ``create_extractor(name)``."""

from loopgnn_ros.core.features.base import (
    EXTRACTOR_NAMES,
    METRICS,
    Extractor,
    ExtractorUnavailableError,
    available_extractors,
    create_extractor,
    empty_features,
    extractor_metric,
)

__all__ = [
    "EXTRACTOR_NAMES",
    "METRICS",
    "Extractor",
    "ExtractorUnavailableError",
    "available_extractors",
    "create_extractor",
    "empty_features",
    "extractor_metric",
]
