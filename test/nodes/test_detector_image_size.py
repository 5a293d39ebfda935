"""The detector node's image preparation with a side taken from the camera's aspect ratio."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest


@pytest.mark.ros
def test_node_keeps_the_camera_aspect_with_image_height_zero(ros_context: Any, tmp_path: Path) -> None:
    """``image_height: 0``: the node prepares TD2's 1024 x 544 frames at 512 x 288, intrinsics per axis."""
    from rclpy.parameter import Parameter

    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.nodes.detector_node import create_node

    values: dict[str, Any] = {
        "image_height": 0,
        "map_path": str(tmp_path / "map.db"),
        "num_threads": 1,
        **{"fx": 477.6, "fy": 477.6, "cx": 512.0, "cy": 272.0, "width": 1024, "height": 544},
    }
    params = [Parameter(k, value=v) for k, v in values.items()]
    node = create_node(context=ros_context, parameter_overrides=params)
    try:
        k = node._prepared(node._raw_intrinsics)
        assert (k.width, k.height) == (512, 288)
        assert (k.fx, k.cx) == pytest.approx((238.8, 256.0))
        assert (k.fy, k.cy) == pytest.approx((477.6 * 288 / 544, 144.0))
        image = np.zeros((544, 1024, 3), np.uint8)
        cfg = node.config
        assert prepare_image(image, cfg.image_width, cfg.image_height).shape == (288, 512, 3)
    finally:
        node.destroy_node()
