"""``pose_graph`` node: keyframes and loop closures in, optimised path, markers and TUM trajectory out.

Wiring only: the graph is :class:`loopgnn_ros.core.posegraph.PoseGraph`. Parameters mirror
:class:`PoseGraphConfig` and :class:`PoseGraphNodeConfig` one-to-one (see ``config/pose_graph.yaml``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import msg_adapters as ma
from loopgnn_ros.core.posegraph import (
    InvalidInputError,
    LoopOutcome,
    PoseGraph,
    PoseGraphConfig,
    PoseGraphStoreError,
    write_tum,
)
from loopgnn_ros.nodes.markers import line_list
from loopgnn_ros.nodes.params import declare_parameters, read_parameters
from loopgnn_ros.nodes.pose_graph_config import PoseGraphNodeConfig, pose_graph_settings
from loopgnn_ros.nodes.runner import run_node
from loopgnn_ros.nodes.tf_broadcast import MapOdomBroadcaster

__all__ = ["PoseGraphNode", "create_node", "main"]


class PoseGraphNode(Node):
    """rclpy node around a :class:`PoseGraph`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pose_graph", **kwargs)
        settings = pose_graph_settings()
        declare_parameters(self, [PoseGraphConfig(), PoseGraphNodeConfig()], settings)
        self.config: PoseGraphConfig = read_parameters(self, PoseGraphConfig, settings)
        self.node_config: PoseGraphNodeConfig = read_parameters(self, PoseGraphNodeConfig, settings)
        nc = self.node_config
        self.graph = PoseGraph.open(nc.map_path, self.config)
        self.skipped: Counter[str] = Counter()
        self.received = Counter[str]()
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=nc.queue_depth, reliability=ReliabilityPolicy.RELIABLE
        )
        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.pub_path = self.create_publisher(PathMsg, "~/path", latched)
        self.pub_markers = self.create_publisher(MarkerArray, "~/graph_markers", latched)
        self.create_subscription(KeyframeMsg, nc.keyframes_topic, self._on_keyframe, reliable)
        self.create_subscription(LoopClosureMsg, nc.loop_closures_topic, self._on_loop, reliable)
        self.create_service(Trigger, "~/save_trajectory", self._on_save)
        self.tf: MapOdomBroadcaster | None = None
        if nc.publish_tf:
            self.tf = MapOdomBroadcaster(self, nc.map_frame, nc.odom_frame, nc.tf_period_s)
        self.get_logger().info(
            f"pose graph ready: {len(self.graph)} keyframes, {self.graph.stats.loops} loops "
            f"({nc.map_path or 'in memory'}), guard {self.config.outlier_guard}, "
            f"kernel {self.config.robust_kernel}; "
            f"listening on {nc.keyframes_topic}, {nc.loop_closures_topic}"
        )
        if len(self.graph):
            self._publish()

    # --------------------------------------------------------------- inputs
    def _skip(self, reason: str, detail: str) -> None:
        self.skipped[reason] += 1
        self.get_logger().warning(f"skipped {reason} ({self.skipped[reason]} so far): {detail}")

    def _on_keyframe(self, msg: Any) -> None:
        self.received["keyframes"] += 1
        try:
            keyframe = ma.keyframe_from_msg(msg)
            added = self.graph.add_keyframe(keyframe)
        except (ValueError, InvalidInputError) as exc:
            self._skip("invalid_keyframe", str(exc))
            return
        except RuntimeError as exc:  # gtsam (e.g. an indeterminant system): keep the node alive
            self._skip("graph_error", f"keyframe {msg.id}: {exc}")
            return
        if added:
            self._publish()

    def _on_loop(self, msg: Any) -> None:
        self.received["loop_closures"] += 1
        try:
            closure = ma.loop_closure_from_msg(msg)
            if self.node_config.extrinsic_from_messages:
                self._adopt_extrinsic(msg)
            status = self.graph.add_loop(closure)
        except (ValueError, InvalidInputError) as exc:
            self._skip("invalid_loop_closure", str(exc))
            return
        except RuntimeError as exc:
            self._skip("graph_error", f"loop {msg.query_id} -> {msg.match_id}: {exc}")
            return
        if status is LoopOutcome.ADDED:
            self.get_logger().info(
                f"loop {closure.query_id} -> {closure.match_id} added "
                f"({'metric' if closure.metric_scale else 'scale-free'}); "
                f"{self.graph.stats.loops_rejected} of {self.graph.stats.loops} "
                "rejected by the guard"
            )
            self._publish()
        elif status is LoopOutcome.PENDING:
            self.get_logger().info(
                f"loop {closure.query_id} -> {closure.match_id} waits for its keyframes "
                f"({self.graph.pending_loops} pending)"
            )

    def _adopt_extrinsic(self, msg: Any) -> None:
        try:
            ext = ma.body_t_camera_from_msg(msg)
        except ValueError:
            return  # an unset extrinsic (zero quaternion): keep the parameter
        if self.graph.set_extrinsic(ext):
            self.get_logger().info("adopted the camera extrinsic of the loop closure messages")

    # --------------------------------------------------------------- outputs
    def _publish(self) -> None:
        frame = self.node_config.map_frame
        trajectory = self.graph.trajectory()
        path = PathMsg()
        path.header = ma.make_header(trajectory[-1].stamp_ns if trajectory else 0, frame)
        path.poses = [ma.stamped_pose_to_pose_stamped(p, frame_id=frame) for p in trajectory]
        self.pub_path.publish(path)
        self.pub_markers.publish(self._markers(path.header))
        if self.tf is not None:
            self.tf.update(self.graph.map_t_odom())

    def _markers(self, header: Any) -> Any:
        est = self.graph.estimate()

        def lines(ns: int, name: str, pairs: Sequence[tuple[int, int]], rgba: tuple[float, ...]) -> Any:
            points = [
                (float(est[k][0, 3]), float(est[k][1, 3]), float(est[k][2, 3])) for p in pairs for k in p
            ]
            return line_list(header, name, ns, points, width=0.05, rgba=(rgba[0], rgba[1], rgba[2], 1.0))

        edges = self.graph.loop_edges()
        accepted = [(e.closure.query_id, e.closure.match_id) for e in edges if e.active]
        rejected = [(e.closure.query_id, e.closure.match_id) for e in edges if not e.active]
        array = MarkerArray()
        array.markers = [
            lines(0, "odometry", self.graph.odometry_edges(), (0.2, 0.4, 1.0)),
            lines(1, "loops", accepted, (0.1, 0.9, 0.2)),
            lines(2, "rejected_loops", rejected, (1.0, 0.1, 0.1)),
        ]
        return array

    def _on_save(self, request: Any, response: Any) -> Any:
        path = Path(self.node_config.trajectory_path)
        trajectory = self.graph.trajectory()
        try:
            write_tum(path, [p.stamp_ns for p in trajectory], [p.pose for p in trajectory])
        except OSError as exc:
            response.success = False
            response.message = f"cannot write {path}: {exc}"
            return response
        response.success = True
        response.message = f"wrote {len(trajectory)} poses to {path}"
        self.get_logger().info(response.message)
        return response

    def shutdown(self) -> None:
        """Close the graph's file."""
        self.graph.close()


def create_node(**kwargs: Any) -> PoseGraphNode:
    """Create a pose-graph node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return PoseGraphNode(**kwargs)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the ``pose_graph`` console script (the ros2/demos ``main()`` idiom)."""
    run_node(PoseGraphNode, "pose graph", (ValueError, PoseGraphStoreError), argv)


if __name__ == "__main__":
    main()
