"""The pose graph's ``map → odom`` correction on ``/tf`` (tf2_msgs/TFMessage), as slam_toolbox sends it."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["MapOdomBroadcaster"]


class MapOdomBroadcaster:
    """Publish ``T_map_odom`` on ``/tf`` when it changes and every ``period_s`` (stamped with the node clock).

    The repetition is what tf2 listeners need: they do not extrapolate, so a transform sent only when the
    graph changes is unusable for the time between two keyframes.
    """

    def __init__(self, node: Any, map_frame: str, odom_frame: str, period_s: float) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        # The QoS of tf2_ros.TransformBroadcaster (DynamicBroadcasterQoS).
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self._node = node
        self._frames = (map_frame, odom_frame)
        self._pub = node.create_publisher(TFMessage, "/tf", qos)
        self._map_t_odom: npt.NDArray[np.float64] | None = None
        if period_s > 0:
            node.create_timer(period_s, self.publish)

    @property
    def map_t_odom(self) -> npt.NDArray[np.float64] | None:
        """Return the correction last set (None before the first keyframe)."""
        return self._map_t_odom

    def update(self, map_t_odom: npt.NDArray[np.float64] | None) -> None:
        """Set the correction and publish it at once."""
        self._map_t_odom = map_t_odom
        self.publish()

    def publish(self) -> None:
        """Send the current correction, if any, stamped now."""
        if self._map_t_odom is None:
            return
        import msg_adapters as ma

        stamp_ns = int(self._node.get_clock().now().nanoseconds)
        parent, child = self._frames
        transform = ma.matrix_to_transform_stamped(self._map_t_odom, stamp_ns, parent, child)
        self._pub.publish(ma.tf_message([transform]))
