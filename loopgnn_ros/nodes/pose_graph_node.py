"""``pose_graph`` node: keyframes and loop closures in, optimised path, markers and TUM trajectory out.

Wiring only: the graph is :class:`loopgnn_ros.core.posegraph.PoseGraph`. Parameters mirror
:class:`PoseGraphConfig` and :class:`PoseGraphNodeConfig` one-to-one (see ``config/pose_graph.yaml``).
The callbacks only queue (:class:`~loopgnn_ros.nodes.pose_graph_inbox.Inbox`); a worker thread drains
the queue in batches, each keyframe followed by its loop closures in one update, and the graph never
falls more than ``max_queued_loops`` closures behind. ``/diagnostics`` reports the backlog. A keyframe
starts a new odometry session when its ``session`` field changes or when the node itself sees the odometry
reset between keyframes (the same :mod:`loopgnn_ros.core.sessions` rule as the detector's); sessions not yet
joined to the first by a loop closure are reported in ``/diagnostics`` and drawn as ``unanchored_sessions``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
from nav_msgs.msg import Path as PathMsg
from rclpy.clock import Clock, ClockType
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
from loopgnn_ros.core.sessions import SessionTracker
from loopgnn_ros.nodes.diagnostics import diagnostic_array, percentile
from loopgnn_ros.nodes.markers import line_list
from loopgnn_ros.nodes.params import declare_parameters, read_parameters, reject_unknown_parameters
from loopgnn_ros.nodes.pose_graph_config import PoseGraphNodeConfig, pose_graph_settings
from loopgnn_ros.nodes.pose_graph_inbox import Batch, Inbox
from loopgnn_ros.nodes.runner import run_node
from loopgnn_ros.nodes.tf_broadcast import MapOdomBroadcaster

__all__ = ["INTERFACES", "PoseGraphNode", "create_node", "help_text", "main"]


class PoseGraphNode(Node):
    """rclpy node around a :class:`PoseGraph`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pose_graph", **kwargs)
        settings = pose_graph_settings()
        declare_parameters(self, [PoseGraphConfig(), PoseGraphNodeConfig()], settings)
        reject_unknown_parameters(self)
        self.config: PoseGraphConfig = read_parameters(self, PoseGraphConfig, settings)
        self.node_config: PoseGraphNodeConfig = read_parameters(self, PoseGraphNodeConfig, settings)
        nc = self.node_config
        self.graph = PoseGraph.open(nc.map_path, self.config, min_free_bytes=round(nc.map_min_free_mb * 1e6))
        ids = self.graph.keyframe_ids
        self._session = self.graph.sessions.session_of(ids[-1]) if ids else 0
        self._sessions = SessionTracker(nc.session, self._session)
        self._msg_session: int | None = None  # the session field of the last keyframe message
        self._last_stamp: int | None = None
        self.skipped: Counter[str] = Counter()
        self.received = Counter[str]()
        self.inbox = Inbox(nc.max_queued_loops)
        self.update_ms: deque[float] = deque(maxlen=1000)
        self._graph_lock = threading.Lock()
        self._unpublished = False  # the graph changed since ~/path was last published
        self._published_at = -math.inf
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=nc.queue_depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL
            if nc.transient_local_inputs
            else DurabilityPolicy.VOLATILE,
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
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # keeps ticking when a replay's /clock stops
        self.create_timer(nc.diagnostics_period_s, self._publish_diagnostics, clock=steady)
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
        self._running = True
        self._worker = threading.Thread(target=self._work_loop, name="pose-graph-worker", daemon=True)
        self._worker.start()

    # --------------------------------------------------------------- inputs
    def _skip(self, reason: str, detail: str) -> None:
        self.skipped[reason] += 1
        self._log("warning", f"skipped {reason} ({self.skipped[reason]} so far): {detail}")

    def _log(self, level: str, text: str) -> None:
        """Log through rclpy while the context lives (the worker may finish a batch after Ctrl-C)."""
        if not self.context.ok():
            return
        if level == "warning":  # one call site per severity: rclpy's logger insists
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _on_keyframe(self, msg: Any) -> None:
        self.received["keyframes"] += 1
        self.inbox.put_keyframe(msg)

    def _on_loop(self, msg: Any) -> None:
        self.received["loop_closures"] += 1
        if not self.inbox.put_loop(msg):
            self.get_logger().warning(
                f"pose graph behind: dropped a queued loop closure ({self.inbox.dropped_loops} so far)"
            )

    # --------------------------------------------------------------- the graph's worker
    def _work_loop(self) -> None:
        while self._running:
            batch = self.inbox.take(timeout=0.2)
            if not batch:
                if self._unpublished and self._path_due():
                    with self._graph_lock:
                        self._publish()
                continue
            try:
                with self._graph_lock:
                    tic = time.perf_counter()
                    changed = self._apply(batch)
                    self._unpublished |= changed
                    if changed and self.tf is not None:
                        self.tf.update(self.graph.map_t_odom())
                    if self._unpublished and self._path_due():
                        self._publish()
                    self.update_ms.append((time.perf_counter() - tic) * 1e3)
            except Exception as exc:  # the context went away under a busy worker: stop quietly
                if not self.context.ok():
                    return
                self._skip("graph_error", f"{type(exc).__name__}: {exc}")
            finally:
                self.inbox.done()

    def _apply(self, batch: Batch) -> bool:
        """Add a batch to the graph; return True if the graph changed.

        Each keyframe is followed by its own loop closures in one update, so a batch that built up while
        the graph was behind is judged keyframe by keyframe, on local windows, as it would have been live;
        closures of keyframes already in the graph go in last, in one update.
        """
        by_query: dict[int, list[Any]] = {}
        for closure in self._closures(batch.loops):
            by_query.setdefault(int(closure.query_id), []).append(closure)
        changed = False
        for msg in batch.keyframes:
            try:
                changed |= self.graph.add_keyframe(self._in_session(ma.keyframe_from_msg(msg), msg))
            except (ValueError, InvalidInputError) as exc:
                self._skip("invalid_keyframe", str(exc))
            except RuntimeError as exc:  # gtsam (e.g. an indeterminant system): keep the node alive
                self._skip("graph_error", f"keyframe {msg.id}: {exc}")
            own = by_query.pop(int(msg.id), None)
            if own:
                changed |= self._add_loops(own)
        rest = [closure for group in by_query.values() for closure in group]
        if rest:
            changed |= self._add_loops(rest)
        return changed

    def _closures(self, msgs: Sequence[Any]) -> list[Any]:
        """Return the valid loop closures of the messages (invalid ones are skipped and counted)."""
        closures = []
        for msg in msgs:
            try:
                closure = ma.loop_closure_from_msg(msg)
                PoseGraph.check_loop(closure)
            except (ValueError, InvalidInputError) as exc:
                self._skip("invalid_loop_closure", str(exc))
                continue
            if self.node_config.extrinsic_from_messages:
                self._adopt_extrinsic(msg)
            closures.append(closure)
        return closures

    def _add_loops(self, closures: Sequence[Any]) -> bool:
        """Add loop closures in one update; return True if any entered the graph."""
        try:
            outcomes = self.graph.add_loops(closures)
        except RuntimeError as exc:
            self._skip("graph_error", f"{len(closures)} loop closures: {exc}")
            return False
        added = sum(o is LoopOutcome.ADDED for o in outcomes)
        pending = sum(o is LoopOutcome.PENDING for o in outcomes)
        stats = self.graph.stats
        self._log(
            "info",
            f"{added} of {len(closures)} loop closures added in one update ({pending} wait for their "
            f"keyframes); {stats.loops_rejected} of {stats.loops} rejected by the guard; "
            f"{self.inbox.queued_loops} queued",
        )
        return added > 0

    def _in_session(self, keyframe: Any, msg: Any) -> Any:
        """Return the keyframe in the graph's session: a new one when the detector's or ours begins."""
        if keyframe.id in self.graph:
            return keyframe  # a duplicate: the graph ignores it
        frames = f"{msg.header.frame_id}>{msg.child_frame_id}"
        if self._last_stamp is not None and keyframe.stamp_ns < self._last_stamp:
            self._sessions.force("keyframe stamps went back")
        self._last_stamp = keyframe.stamp_ns
        reset = self._sessions.observe(keyframe.stamp_ns, keyframe.pose, keyframe.covariance, frames)
        changed = self._msg_session is not None and keyframe.session != self._msg_session
        self._msg_session = keyframe.session
        if (reset or changed) and len(self.graph):
            self._session += 1
            why = f"the detector's session {keyframe.session}" if changed else self._sessions.last_reason
            self._log("info", f"keyframe {keyframe.id} starts session {self._session} ({why})")
        return replace(keyframe, session=self._session)

    def _adopt_extrinsic(self, msg: Any) -> None:
        try:
            ext = ma.body_t_camera_from_msg(msg)
        except ValueError:
            return  # an unset extrinsic (zero quaternion): keep the parameter
        if self.graph.set_extrinsic(ext):
            self._log("info", "adopted the camera extrinsic of the loop closure messages")

    # --------------------------------------------------------------- outputs
    def _path_due(self) -> bool:
        return time.monotonic() - self._published_at >= self.node_config.path_period_s

    def _publish(self) -> None:
        """Publish the path, the markers and the ``map -> odom`` correction of the graph as it is now."""
        frame = self.node_config.map_frame
        est = self.graph.estimate()
        trajectory = self.graph.trajectory(est)
        path = PathMsg()
        path.header = ma.make_header(trajectory[-1].stamp_ns if trajectory else 0, frame)
        path.poses = ma.stamped_poses_to_pose_stamped(trajectory, frame_id=frame)
        self.pub_path.publish(path)
        self.pub_markers.publish(self._markers(path.header, est))
        if self.tf is not None:
            self.tf.update(self.graph.map_t_odom())
        self._unpublished = False
        self._published_at = time.monotonic()

    def _markers(self, header: Any, est: dict[int, Any]) -> Any:

        def lines(ns: int, name: str, pairs: Sequence[tuple[int, int]], rgba: tuple[float, ...]) -> Any:
            points = [
                (float(est[k][0, 3]), float(est[k][1, 3]), float(est[k][2, 3])) for p in pairs for k in p
            ]
            return line_list(header, name, ns, points, width=0.05, rgba=(rgba[0], rgba[1], rgba[2], 1.0))

        edges = self.graph.loop_edges()
        accepted = [(e.closure.query_id, e.closure.match_id) for e in edges if e.active]
        rejected = [(e.closure.query_id, e.closure.match_id) for e in edges if not e.active]
        loose = set(self.graph.unanchored_sessions())
        odometry = self.graph.odometry_edges()
        unanchored = [(a, b) for a, b in odometry if self.graph.sessions.session_of(a) in loose]
        loose_edges = set(unanchored)
        anchored = [e for e in odometry if e not in loose_edges]
        array = MarkerArray()
        array.markers = [
            lines(0, "odometry", anchored, (0.2, 0.4, 1.0)),
            lines(1, "loops", accepted, (0.1, 0.9, 0.2)),
            lines(2, "rejected_loops", rejected, (1.0, 0.1, 0.1)),
            lines(3, "unanchored_sessions", unanchored, (1.0, 0.6, 0.0)),
        ]
        return array

    def _on_save(self, request: Any, response: Any) -> Any:
        path = Path(self.node_config.trajectory_path)
        with self._graph_lock:
            trajectory = self.graph.trajectory()
            pending = self.graph.pending_loops
        queued = self.inbox.queued_loops
        try:
            write_tum(path, [p.stamp_ns for p in trajectory], [p.pose for p in trajectory])
        except OSError as exc:
            response.success = False
            response.message = f"cannot write {path}: {exc}"
            return response
        response.success = True
        response.message = (
            f"wrote {len(trajectory)} poses to {path}; {queued} loop closures queued, "
            f"{pending} waiting for their keyframes"
        )
        self.get_logger().info(response.message)
        return response

    def diagnostics_values(self) -> dict[str, str]:
        """Return the key/values of the pose graph's diagnostic status: graph, backlog and update time."""
        # The inbox first: the worker updates the graph before it empties its batch, so a backlog read as
        # zero means the graph's figures below already hold every closure taken from it.
        backlog = {
            "queued_loops": str(self.inbox.queued_loops),
            "queued_loops_peak": str(self.inbox.peak_loops),
            "max_queued_loops": str(self.inbox.max_loops),
            "queued_keyframes": str(self.inbox.queued_keyframes),
            "dropped_loops": str(self.inbox.dropped_loops),
        }
        stats = self.graph.stats
        window = list(self.update_ms)
        values = {
            "keyframes": str(stats.keyframes),
            "received_keyframes": str(self.received["keyframes"]),
            "received_loops": str(self.received["loop_closures"]),
            "loops": str(stats.loops),
            "duplicates": str(stats.duplicates),
            "loops_rejected": str(stats.loops_rejected),
            "loops_rotation_only": str(stats.loops_rotation_only),
            "loops_failed": str(stats.loops_failed),
            "isam_failures": str(stats.isam_failures),
            "loops_redundant": str(stats.loops_redundant),
            "variables": str(self.graph.variable_count),
            "keyframes_merged": str(stats.keyframes_merged),
            "quick_rejections": str(stats.quick_rejections),
            "gnc_runs": str(stats.gnc_runs),
            "loops_pending": str(self.graph.pending_loops),
            **backlog,
            "skipped_total": str(sum(self.skipped.values())),
            "sessions": str(len(self.graph.sessions.sessions)),
            "sessions_unanchored": str(len(self.graph.unanchored_sessions())),
            "store_write_failures": str(self.graph.store_write_failures),
            "update_ms_p50": f"{percentile(window, 50):.2f}",
            "update_ms_p95": f"{percentile(window, 95):.2f}",
        }
        for reason, count in sorted(self.skipped.items()):
            values[f"skipped: {reason}"] = str(count)
        return values

    def _publish_diagnostics(self) -> None:
        values = self.diagnostics_values()
        problems = int(values["dropped_loops"]) + int(values["skipped_total"])
        name = f"{self.get_name()}: pose graph"
        stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(diagnostic_array(name, values, stamp, problems))

    def shutdown(self) -> None:
        """Stop the worker (it finishes its batch), add what is still queued, then close the graph's file.

        Everything received is in the graph and its file when this returns (keyframes and loop closures the
        detector acknowledged are not lost by a graceful stop).
        """
        self._running = False
        self.inbox.close()
        self._worker.join(timeout=60.0)
        rest = self.inbox.take(timeout=0.0)
        if rest:
            with self._graph_lock:
                try:
                    self._unpublished |= self._apply(rest)
                finally:
                    self.inbox.done()
        if self._unpublished and self.context.ok():
            with self._graph_lock:
                self._publish()
        self._log(
            "info",
            f"stopped: {len(self.graph)} keyframes, {self.graph.stats.loops} loops in the graph (received "
            f"{self.received['keyframes']} keyframes, {self.received['loop_closures']} loop closures)",
        )
        self.graph.close()


def create_node(**kwargs: Any) -> PoseGraphNode:
    """Create a pose-graph node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return PoseGraphNode(**kwargs)


#: the pose graph's topics and services, for ``--help``
INTERFACES = (
    "subscribes  <keyframes_topic> (loopgnn_interfaces/Keyframe), <loop_closures_topic> "
    "(loopgnn_interfaces/LoopClosure)",
    "publishes   ~/path (nav_msgs/Path, latched), ~/graph_markers (visualization_msgs/MarkerArray, latched)",
    "publishes   /diagnostics (diagnostic_msgs/DiagnosticArray): graph size, backlog, update time",
    "service     ~/save_trajectory (std_srvs/Trigger): write trajectory_path (TUM); says what is queued",
)


def help_text(prog: str) -> str:
    """Return the ``pose_graph --help`` text: parameters with defaults and ranges, topics, services."""
    from loopgnn_ros.nodes.node_help import node_help

    summary = (
        "The pose graph node: keyframes and loop closures of the detector in, the optimised trajectory out "
        "(gtsam iSAM2 with an outlier guard); a keyframe's loop closures enter in one update. "
        f"For a dataset's bags: {prog} --ros-args --params-file config/td2.yaml (or nclt.yaml)."
    )
    configs = [PoseGraphConfig(), PoseGraphNodeConfig()]
    return node_help(prog, summary, configs, pose_graph_settings(), INTERFACES)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the ``pose_graph`` console script (the ros2/demos ``main()`` idiom)."""
    run_node(PoseGraphNode, "pose graph", (ValueError, PoseGraphStoreError), argv, help_text)


if __name__ == "__main__":
    main()
