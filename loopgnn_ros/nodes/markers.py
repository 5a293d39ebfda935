"""RViz markers of the nodes: line lists of graph edges."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["line_list"]


def line_list(
    header: object,
    ns: str,
    marker_id: int,
    points: Iterable[tuple[float, float, float]],
    *,
    width: float,
    rgba: tuple[float, float, float, float],
) -> object:
    """Return a ``visualization_msgs/Marker`` LINE_LIST through ``points`` (taken two by two)."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker

    marker = Marker()
    marker.header = header
    marker.ns = ns
    marker.id = marker_id
    marker.type = Marker.LINE_LIST
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = width
    marker.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    marker.points = [Point(x=x, y=y, z=z) for x, y, z in points]
    return marker
