"""RViz markers of the nodes: a growing line list made once per edge."""

from __future__ import annotations

import pytest


@pytest.mark.ros
def test_edge_lines_grow_by_edge_and_keep_published_markers_as_they_were() -> None:
    from std_msgs.msg import Header
    from visualization_msgs.msg import Marker

    from loopgnn_ros.nodes.markers import EdgeLines

    lines = EdgeLines()
    for k in range(4):
        lines.add_position(k, (float(k), 2.0 * k, 0.5))
    lines.add_edge(3, 1)
    lines.add_edge(2, 9)  # keyframe 9 has no position: left out
    first = lines.marker(Header(frame_id="odom"), "loops", 0, width=0.1, rgba=(1.0, 0.0, 0.0, 1.0))
    assert first.type == Marker.LINE_LIST and first.header.frame_id == "odom" and len(lines) == 1
    assert [(p.x, p.y, p.z) for p in first.points] == [(3.0, 6.0, 0.5), (1.0, 2.0, 0.5)]
    lines.add_edge(0, 2)
    second = lines.marker(Header(frame_id="odom"), "loops", 0, width=0.1, rgba=(1.0, 0.0, 0.0, 1.0))
    assert len(first.points) == 2 and len(second.points) == 4 and len(lines) == 2
    assert (second.points[2].x, second.points[3].y) == (0.0, 4.0)
    assert (second.color.r, second.scale.x) == (1.0, 0.1)
