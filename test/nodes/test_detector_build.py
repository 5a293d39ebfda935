"""The detector node's parameters reach the parts they name (``build_detector``, no rclpy needed)."""

from __future__ import annotations

import pytest

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.types import CameraIntrinsics
from loopgnn_ros.nodes.detector_build import build_detector
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig

INTRINSICS = CameraIntrinsics(fx=240.0, fy=240.0, cx=256.0, cy=256.0, width=512, height=512)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_extractor_threads_set_the_extraction_sessions_threads(threads: int) -> None:
    config = DetectorConfig(extractor_backend="onnxruntime")
    node_config = DetectorNodeConfig(num_threads=1, extractor_threads=threads)
    detector = build_detector(config, node_config, INTRINSICS)
    try:
        session = detector.extractor._model.net.session  # type: ignore[union-attr]
        assert session.get_session_options().intra_op_num_threads == threads
    finally:
        detector.close()
        detector.store.close()
