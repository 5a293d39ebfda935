"""``config/loopgnn.rviz``: fixed frame ``map``, the path, the loop and keyframe markers, TF; installed."""

from __future__ import annotations

import pytest
import rviz_config
from colcon_workspace import Workspace

from loopgnn_ros.nodes.pose_graph_config import PoseGraphNodeConfig


def test_the_view_shows_path_markers_and_tf_in_the_map_frame() -> None:
    config = rviz_config.load()
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == PoseGraphNodeConfig().map_frame
    topics = {d.topic: d for d in rviz_config.topic_displays(config)}
    assert set(topics) == {"/tf", "/pose_graph/path", "/pose_graph/graph_markers", "/detector/loop_markers"}
    # The pose graph's outputs are latched: RViz gets them when it starts late only with Transient Local.
    assert topics["/pose_graph/path"].transient_local
    assert topics["/pose_graph/graph_markers"].transient_local
    assert not topics["/detector/loop_markers"].transient_local


@pytest.mark.slow
def test_the_view_is_installed(colcon_ws: Workspace) -> None:
    installed = colcon_ws.install / "loopgnn_ros" / "share" / "loopgnn_ros" / "config" / "loopgnn.rviz"
    assert installed.read_text() == rviz_config.RVIZ.read_text()
