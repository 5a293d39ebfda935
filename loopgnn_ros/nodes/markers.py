"""RViz markers of the nodes: line lists of graph edges."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = ["EdgeLines", "line_list"]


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


class EdgeLines:
    """A growing LINE_LIST of edges between keyframes whose points are made once per edge, not per message.

    A marker of every loop closure so far, rebuilt point by point for each message, cost the detector
    O(closures) of Python per keyframe (half its time after 2,400 keyframes of the soak run).
    """

    def __init__(self) -> None:
        self._positions: dict[int, tuple[float, float, float]] = {}
        self._points: list[object] = []

    def add_position(self, keyframe_id: int, xyz: Iterable[float]) -> None:
        """Record where a keyframe is (its position does not change afterwards)."""
        x, y, z = (float(v) for v in xyz)
        self._positions[int(keyframe_id)] = (x, y, z)

    def add_edge(self, a: int, b: int) -> None:
        """Add the edge between two keyframes; an edge to a keyframe without a position is left out."""
        from geometry_msgs.msg import Point

        start, end = self._positions.get(int(a)), self._positions.get(int(b))
        if start is not None and end is not None:
            self._points.extend(Point(x=x, y=y, z=z) for x, y, z in (start, end))

    def __len__(self) -> int:
        return len(self._points) // 2

    def marker(
        self, header: object, ns: str, marker_id: int, *, width: float, rgba: tuple[float, ...]
    ) -> object:
        """Return the ``visualization_msgs/Marker`` of every edge so far."""
        marker: Any = line_list(
            header, ns, marker_id, [], width=width, rgba=(rgba[0], rgba[1], rgba[2], rgba[3])
        )
        marker.points = list(self._points)
        return marker
