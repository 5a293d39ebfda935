"""``detector``: the loop-closure detector node (rclpy wiring around :class:`LoopDetector`).

Subscribes to an image (raw or compressed), nav_msgs/Odometry and sensor_msgs/CameraInfo; pairs image
and odometry by stamp; selects a keyframe every ``keyframe_distance_m`` of path; runs the detector off
the callback thread through a bounded work queue, on two pipelined threads (keyframe k+1 is extracted while
keyframe k is scored and verified, :mod:`loopgnn_ros.core.pipeline`); publishes ``~/keyframes``,
``~/loop_closures``, ``~/loop_markers`` and ``/diagnostics``; serves ``~/save_map``. An odometry reset (a
jump, a covariance reset, new frames) starts a new odometry session (:mod:`loopgnn_ros.core.sessions`)
that the keyframes carry; a backwards jump of the node clock (``use_sim_time`` with a bag replayed in a
loop) empties the pairing buffers and starts a new session too. The ROS-free parts live beside it:
parameters in :mod:`~loopgnn_ros.nodes.detector_config`, loading in :mod:`~loopgnn_ros.nodes.detector_build`.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from diagnostic_msgs.msg import DiagnosticArray
from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import msg_adapters as ma
from loopgnn_ros.core.detector import STAGES, DetectionResult, DetectorConfig
from loopgnn_ros.core.geometry import is_valid_pose
from loopgnn_ros.core.image import prepare_image, prepared_intrinsics
from loopgnn_ros.core.keyframes import KeyframeSelector
from loopgnn_ros.core.pipeline import Pipeline
from loopgnn_ros.core.scoring import ImageScorer
from loopgnn_ros.core.sessions import SessionTracker
from loopgnn_ros.core.sync import ApproximateTimePairer
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.nodes.detector_build import build_detector
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig, detector_settings
from loopgnn_ros.nodes.diagnostics import detector_diagnostics, diagnostic_array
from loopgnn_ros.nodes.markers import EdgeLines
from loopgnn_ros.nodes.params import declare_parameters, read_parameters, reject_unknown_parameters
from loopgnn_ros.nodes.runner import run_node
from loopgnn_ros.nodes.work_queue import DropOldestQueue

__all__ = ["INTERFACES", "OUTPUT_HISTORY", "DetectorNode", "create_node", "help_text", "main"]

#: keyframes and loop closures kept (TRANSIENT_LOCAL) for subscribers that match after they were published
OUTPUT_HISTORY = 1000


@dataclass(frozen=True)
class _Work:
    stamp_ns: int
    pose: npt.NDArray[np.float64]
    covariance: npt.NDArray[np.float64]
    frame_id: str
    child_frame_id: str
    image_msg: Any
    session: int = 0
    epoch: int = 0  # counts backwards clock jumps: a new epoch restarts the detector's stamp order
    queued_at: float = field(default_factory=time.monotonic)  # when it entered the work queue


@dataclass(frozen=True)
class _Prepared:
    """A keyframe's work after the first pipeline stage: its features, ready for scoring."""

    work: _Work
    features: Features
    intrinsics: CameraIntrinsics
    extract_ms: float
    image: npt.NDArray[np.uint8] | None = None  # the prepared image, kept for whole-image scorers


class DetectorNode(Node):
    """rclpy node around a :class:`LoopDetector`."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare and read the parameters, load the detector and its map, start the worker thread.

        Raises:
            ValueError: for a bad parameter (one line naming it and its range) or a bad file.
            FileNotFoundError: if the vocabulary file does not exist.
        """
        super().__init__("detector", **kwargs)
        settings = detector_settings()
        declare_parameters(self, [DetectorConfig(), DetectorNodeConfig()], settings)
        reject_unknown_parameters(self)
        self.config: DetectorConfig = read_parameters(self, DetectorConfig, settings)
        self.node_config: DetectorNodeConfig = read_parameters(self, DetectorNodeConfig, settings)
        nc = self.node_config
        self.body_t_camera = nc.body_t_camera.matrix()
        self._raw_intrinsics: CameraIntrinsics | None = None
        if nc.fx > 0 and nc.fy > 0 and nc.width > 0 and nc.height > 0:
            self._raw_intrinsics = CameraIntrinsics(nc.fx, nc.fy, nc.cx, nc.cy, nc.width, nc.height)
        # a square stand-in until the camera is known (one side may be 0: taken from its aspect ratio)
        side = self.config.image_width or self.config.image_height
        placeholder = CameraIntrinsics(1.0, 1.0, 0.0, 0.0, side, side)
        self.detector = build_detector(self.config, nc, self._prepared(placeholder))
        self._lines = EdgeLines()  # the loop closures' marker, in the odometry frame
        self._markers_lock = threading.Lock()
        self._markers_new, self._markers_at = False, -math.inf
        for kf in self.detector.store.keyframes():
            self._lines.add_position(kf.id, kf.pose[:3, 3])
        self._closures_loaded = 0
        for c in self.detector.store.closures():
            self._lines.add_edge(c.query_id, c.match_id)
            self._closures_loaded += 1
        self._frame_id = "odom"
        last = self.detector.store.max_id()
        self.sessions = SessionTracker(
            nc.session, 0 if last is None else self.detector.store.keyframe(last).session
        )
        self.clock_jumps_back = 0
        self._epoch = self._epoch_done = 0
        self.selector = KeyframeSelector(nc.keyframe_distance_m)
        self.pairer: ApproximateTimePairer[Any] = ApproximateTimePairer(
            ["image", "odometry"],
            slop_ns=int(nc.pairing_tolerance_s * 1e9),
            queue_size=nc.pairing_queue_size,
            max_age_ns=int(nc.pairing_max_age_s * 1e9),
        )
        self.queue: DropOldestQueue[_Work] = DropOldestQueue(nc.queue_size)
        self.skipped: Counter[str] = Counter()
        self.keyframes_done = 0
        self.closures_done = self._closures_loaded
        # per stage, and "in_node": from the work queue to publication (queue and hand-off waits included)
        self.latency: dict[str, deque[float]] = {s: deque(maxlen=1000) for s in (*STAGES, "in_node")}
        self._lock = threading.Lock()
        self._create_interfaces()
        self.pipeline: Pipeline[_Work, _Prepared] = Pipeline(
            self.queue, self._prepare, self._finish, self._on_error, pipelined=nc.pipeline, name="detector"
        ).start()
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(
                min_forward=None,
                min_backward=Duration(nanoseconds=-max(1, round(nc.clock_jump_back_s * 1e9))),
                on_clock_change=False,
            ),
            post_callback=self._on_clock_jump,
        )
        self.get_logger().info(
            f"detector ready: scorer {self.detector.scorer.name}, extractor {self.config.extractor}, "
            f"{len(self.detector)} keyframes in the map, image {nc.image_topic} ({nc.image_transport})"
        )

    def _create_interfaces(self) -> None:
        """Create the publishers, subscriptions, the ``~/save_map`` service and the diagnostics timer."""
        nc = self.node_config
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE
        )
        # the outputs keep their history for subscribers that match late (discovery under load, a pose
        # graph started after the detector); VOLATILE subscribers are served as before
        kept = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=OUTPUT_HISTORY,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.pub_keyframes = self.create_publisher(KeyframeMsg, "~/keyframes", kept)
        self.pub_closures = self.create_publisher(LoopClosureMsg, "~/loop_closures", kept)
        self.pub_markers = self.create_publisher(MarkerArray, "~/loop_markers", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if nc.image_transport == "compressed":
            self.create_subscription(
                CompressedImage, f"{nc.image_topic}/compressed", self._on_image, reliable
            )
        else:
            self.create_subscription(Image, nc.image_topic, self._on_image, reliable)
        self.create_subscription(Odometry, nc.odometry_topic, self._on_odometry, reliable)
        self.create_subscription(CameraInfo, nc.camera_info_topic, self._on_camera_info, reliable)
        self.create_service(Trigger, "~/save_map", self._on_save_map)
        # wall-clock period: with use_sim_time a ROS-time timer stops when the bag (and /clock) ends
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(nc.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self.create_timer(0.2, self._publish_markers, clock=steady)

    # --------------------------------------------------------------- intrinsics
    def _prepared(self, raw: CameraIntrinsics) -> CameraIntrinsics:
        return prepared_intrinsics(raw, self.config.image_width, self.config.image_height)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        if self._raw_intrinsics is not None and self.node_config.fx > 0:
            return
        try:
            intr = ma.camera_info_to_intrinsics(msg)
        except ValueError as exc:
            self._skip("bad camera_info", str(exc))
            return
        self._raw_intrinsics = intr

    # --------------------------------------------------------------- inputs
    def _skip(self, reason: str, detail: str = "") -> None:
        with self._lock:
            self.skipped[reason] += 1
            count = self.skipped[reason]
        if count <= 3 or count % 100 == 0:
            self.get_logger().warning(
                f"skipped input ({reason}, {count} so far){': ' + detail if detail else ''}"
            )

    def _on_image(self, msg: Any) -> None:
        try:
            stamp = ma.stamp_to_ns(msg.header.stamp)
        except ValueError as exc:
            self._skip("bad image stamp", str(exc))
            return
        self._push("image", stamp, msg)

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            pose = ma.odometry_to_stamped_pose(msg)
            stamp = pose.stamp_ns
        except ValueError as exc:
            self._skip("invalid odometry pose", str(exc))
            return
        if not is_valid_pose(pose.pose):
            self._skip("invalid odometry pose", "not a finite rigid transform")
            return
        frames = f"{msg.header.frame_id}>{msg.child_frame_id}"
        if self.sessions.observe(stamp, pose.pose, pose.covariance, frames):
            self.selector.reset()  # the first pose of the new session is a keyframe
            self.get_logger().warning(
                f"odometry reset ({self.sessions.last_reason}): keyframes from stamp {stamp} ns are in "
                f"odometry session {self.sessions.session}"
            )
        item = (pose, msg.header.frame_id, msg.child_frame_id, self.sessions.session)
        self._push("odometry", stamp, item)

    def _on_clock_jump(self, jump: TimeJump) -> None:
        """The node clock jumped back (a bag replayed in a loop): reset the pairing, start a new session."""
        with self._lock:
            self.clock_jumps_back += 1
            self._epoch += 1
        self.pairer.reset()
        self.selector.reset()
        self.sessions.force(f"clock jumped back by {-jump.delta.nanoseconds * 1e-9:.3f} s")
        self.get_logger().warning(
            f"the clock jumped back by {-jump.delta.nanoseconds * 1e-9:.3f} s (a bag replayed in a loop?): "
            f"pairing buffers emptied, keyframes continue at id {self.detector.next_id} in a new session"
        )

    def _push(self, stream: str, stamp: int, item: Any) -> None:
        before = self.pairer.stats.out_of_order[stream]
        # arrival on the monotonic clock: a stream served late by a busy executor is not a silent one
        matches = self.pairer.push(stream, stamp, item, time.monotonic_ns())
        if self.pairer.stats.out_of_order[stream] > before:
            self._skip(f"out-of-order {stream} stamp", f"stamp {stamp} ns is not newer than the last one")
        for match in matches:
            pose, frame_id, child, session = match.items["odometry"]
            if not self.selector.offer(match.stamp_ns, pose.pose):
                continue
            image = match.items["image"]
            args = (match.stamp_ns, pose.pose, pose.covariance, frame_id, child, image, session, self._epoch)
            work = _Work(*args)
            if not self.queue.put(work):
                self.get_logger().warning(
                    f"detector behind: dropped a keyframe ({self.queue.dropped} so far)"
                )

    # --------------------------------------------------------------- work
    def _on_error(self, exc: BaseException) -> bool:
        """Count a keyframe's processing error and go on; False (stop quietly) once the context is shut."""
        if not self.context.ok():  # Ctrl-C shut the context under a busy worker
            return False
        self._skip("processing error", f"{type(exc).__name__}: {exc}")
        return True

    def _prepare(self, work: _Work) -> _Prepared | None:
        """First stage: decode, prepare and extract the keyframe's image (None = skipped)."""
        if self._raw_intrinsics is None:
            self._skip("no camera intrinsics yet", "waiting for CameraInfo or fx/fy/cx/cy parameters")
            return None
        try:
            image = ma.decode_image_msg(work.image_msg, max_pixels=self.node_config.max_image_pixels)
        except ValueError as exc:
            self._skip("bad image", str(exc))
            return None
        raw = self._raw_intrinsics
        if self.node_config.width <= 0 and (image.shape[1], image.shape[0]) != (raw.width, raw.height):
            self._skip("image size differs from camera_info", f"{image.shape[1]}x{image.shape[0]}")
            return None
        valid = self.node_config.valid_rows or None
        prepared = prepare_image(image, self.config.image_width, self.config.image_height, valid_rows=valid)
        extractor = self.detector.extractor
        if extractor is None:  # build_detector always gives the node one
            raise RuntimeError("the detector node has no feature extractor")
        tic = time.perf_counter()
        features = extractor.extract(prepared)
        kept = prepared if isinstance(self.detector.scorer, ImageScorer) else None
        return _Prepared(work, features, self._prepared(raw), (time.perf_counter() - tic) * 1e3, kept)

    def _finish(self, item: _Prepared) -> None:
        """Second stage: score and verify the keyframe against the map, add it, publish."""
        work = item.work
        self.detector.intrinsics = item.intrinsics
        if work.epoch != self._epoch_done:
            self.detector.restart_clock()
            self._epoch_done = work.epoch
        keyframe = Keyframe(self.detector.next_id, work.stamp_ns, work.pose, work.covariance, work.session)
        result = self.detector.process_features(keyframe, item.features, item.image)
        result.timings_ms["extract"] = item.extract_ms
        result.timings_ms["total"] += item.extract_ms
        self._frame_id = work.frame_id or self._frame_id
        self._publish(keyframe, work, result)

    def _publish(self, keyframe: Keyframe, work: _Work, result: DetectionResult) -> None:
        self.pub_keyframes.publish(ma.keyframe_to_msg(keyframe, work.frame_id, work.child_frame_id))
        with self._markers_lock:
            self._lines.add_position(keyframe.id, keyframe.pose[:3, 3])
            for closure in result.closures:
                self._lines.add_edge(closure.query_id, closure.match_id)
        for closure in result.closures:
            self.pub_closures.publish(ma.loop_closure_to_msg(closure, work.frame_id, self.body_t_camera))
            self.get_logger().info(
                f"loop {closure.query_id} -> {closure.match_id}: score {closure.score:.2f}, "
                f"inliers {closure.inliers} ({closure.inlier_ratio:.2f})"
            )
        with self._lock:
            self.keyframes_done += 1
            self.closures_done += len(result.closures)
            for stage, value in result.timings_ms.items():
                self.latency.setdefault(stage, deque(maxlen=1000)).append(value)
            self.latency["in_node"].append((time.monotonic() - work.queued_at) * 1e3)
        if result.closures:
            self._publish_markers(new=True)

    def _publish_markers(self, new: bool = False) -> None:
        """Publish the loop closures' marker if it changed and ``markers_period_s`` has passed."""
        with self._markers_lock:
            self._markers_new |= new
            period = self.node_config.markers_period_s
            if not self._markers_new or time.monotonic() - self._markers_at < period:
                return
            header = Header(frame_id=self._frame_id, stamp=self.get_clock().now().to_msg())
            array = MarkerArray()
            array.markers.append(
                self._lines.marker(header, "loop_closures", 0, width=0.1, rgba=(1.0, 0.2, 0.2, 1.0))
            )
            self._markers_new, self._markers_at = False, time.monotonic()
        self.pub_markers.publish(array)

    # --------------------------------------------------------------- services, diagnostics
    def _on_save_map(self, request: Any, response: Any) -> Any:
        store = self.detector.store
        if store.path is None:
            response.success = False
            response.message = "the map is in memory (map_path is empty): set map_path to keep it"
            return response
        try:
            store.flush()
        except Exception as exc:
            response.success = False
            response.message = f"could not save the map to {store.path}: {exc}"
            return response
        response.success = store.in_memory_keyframes == 0
        response.message = f"saved {len(store) - store.in_memory_keyframes} keyframes to {store.path}"
        if store.in_memory_keyframes:
            response.message += (
                f"; the disk is full: {store.in_memory_keyframes} keyframes are in memory only"
            )
        return response

    def diagnostics_values(self) -> dict[str, str]:
        """Return the key/values of the detector's diagnostic status."""
        with self._lock:
            return detector_diagnostics(
                keyframes=self.keyframes_done,
                map_keyframes=len(self.detector),
                loop_closures=self.closures_done,
                candidates_followed=self.detector.guide.suggested,
                queue_depth=len(self.queue),
                dropped_keyframes=self.queue.dropped,
                pairing_unmatched=self.pairer.stats.unmatched,
                skipped=self.skipped,
                latency=self.latency,
                extra={
                    "session": str(self.sessions.session),
                    "clock_jumps_back": str(self.clock_jumps_back),
                    "pipelined": str(self.pipeline.pipelined).lower(),
                    "in_work": str(self.pipeline.in_flight),
                    "map_write_failures": str(self.detector.store.write_failures),
                    "map_keyframes_in_memory": str(self.detector.store.in_memory_keyframes),
                    "vocabulary": self.detector.vocabulary_state,
                    "keyframe_subscribers": str(self.pub_keyframes.get_subscription_count()),
                },
            )

    def _publish_diagnostics(self) -> None:
        name = f"{self.get_name()}: loop closure detector"
        stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(diagnostic_array(name, self.diagnostics_values(), stamp))

    def shutdown(self) -> None:
        """Finish (and publish) the keyframes in work, then flush and close the map.

        In work are those being extracted, waiting in the pipeline's hand-off or being verified. Keyframes
        still queued were never acknowledged on ``~/keyframes``: they are dropped, and counted in the log
        line.
        """
        self.pipeline.stop(timeout=60.0)  # before closing the queue: a closed queue still hands out items
        self.queue.close()
        self._wait_delivered()
        left = len(self.queue)
        store = self.detector.store
        count, where = len(store), store.path or "(in memory)"
        self.detector.close()
        store.close()
        if self.context.ok():
            self.get_logger().info(
                f"stopped: {count} keyframes in the map {where}, {left} queued keyframes not processed"
            )

    def _wait_delivered(self, timeout_s: float = 5.0) -> None:
        """Wait until the subscribers acknowledged the last keyframe and its closures (reliable QoS).

        Without it the process can exit with the last messages still in the middleware, and a pose graph
        that got a keyframe but not its closures waits for them forever.
        """
        if not self.context.ok():
            return
        from rclpy.duration import Duration

        for publisher in (self.pub_keyframes, self.pub_closures):
            if not publisher.wait_for_all_acked(Duration(seconds=timeout_s)):
                self.get_logger().warning(f"{publisher.topic_name}: not every subscriber acknowledged")


def create_node(**kwargs: Any) -> DetectorNode:
    """Create a detector node (rclpy must be initialised); kwargs go to ``rclpy.node.Node``."""
    return DetectorNode(**kwargs)


#: the detector's topics and services, for ``--help``
INTERFACES = (
    "subscribes  <image_topic> (sensor_msgs/Image; image_transport compressed: <image_topic>/compressed, "
    "sensor_msgs/CompressedImage)",
    "subscribes  <camera_info_topic> (sensor_msgs/CameraInfo), <odometry_topic> (nav_msgs/Odometry)",
    "publishes   ~/keyframes (loopgnn_interfaces/Keyframe), ~/loop_closures (loopgnn_interfaces/LoopClosure)",
    f"            reliable, transient local: the last {OUTPUT_HISTORY} reach a subscriber that joins late",
    "publishes   ~/loop_markers (visualization_msgs/MarkerArray), /diagnostics "
    "(diagnostic_msgs/DiagnosticArray)",
    "service     ~/save_map (std_srvs/Trigger): flush the map file",
)


def help_text(prog: str) -> str:
    """Return the ``detector --help`` text: parameters with defaults and ranges, topics, services."""
    from loopgnn_ros.nodes.node_help import node_help

    summary = (
        "The loop-closure detector node: pairs images with odometry, selects a keyframe every "
        "keyframe_distance_m, retrieves, scores and verifies loop candidates and publishes loop closures. "
        "For a dataset's bags start it with its parameter file: "
        f"{prog} --ros-args --params-file config/td2.yaml (or nclt.yaml)."
    )
    configs = [DetectorConfig(), DetectorNodeConfig()]
    return node_help(prog, summary, configs, detector_settings(), INTERFACES)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the ``detector`` console script (the ros2/demos ``main()`` idiom)."""
    run_node(DetectorNode, "detector", (ValueError, FileNotFoundError, RuntimeError), argv, help_text)


if __name__ == "__main__":
    main()
