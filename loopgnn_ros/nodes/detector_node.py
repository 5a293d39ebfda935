"""``detector``: the loop-closure detector node (rclpy wiring around :class:`LoopDetector`).

Subscribes to an image (raw or compressed), nav_msgs/Odometry and sensor_msgs/CameraInfo; pairs image
and odometry by stamp; selects a keyframe every ``keyframe_distance_m`` of path; runs the detector off
the callback thread through a bounded work queue; publishes ``~/keyframes``, ``~/loop_closures``,
``~/loop_markers`` and ``/diagnostics``; serves ``~/save_map``.
"""

from __future__ import annotations

import logging
import sys
import threading
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.detector import STAGES, DetectionResult, DetectorConfig, LoopDetector
from loopgnn_ros.core.geometry import is_valid_pose
from loopgnn_ros.core.types import CameraIntrinsics, Keyframe
from loopgnn_ros.nodes.params import ParamSpec, declare_parameters, read_parameters

__all__ = [
    "SPECS",
    "DetectorNodeConfig",
    "DropOldestQueue",
    "Extrinsic",
    "build_detector",
    "main",
]

_LOG = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class Extrinsic:
    """Camera optical frame in the body frame (``T_body_camera``): translation and roll/pitch/yaw."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll_deg: float = -90.0
    pitch_deg: float = 0.0
    yaw_deg: float = -90.0

    def matrix(self) -> npt.NDArray[np.float64]:
        """Return the 4x4 ``T_body_camera`` (extrinsic x-y-z Euler angles, as the dataset configs)."""
        from scipy.spatial.transform import Rotation

        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler(
            "xyz", [self.roll_deg, self.pitch_deg, self.yaw_deg], degrees=True
        ).as_matrix()
        pose[:3, 3] = [self.x, self.y, self.z]
        return pose


@dataclass(frozen=True)
class DetectorNodeConfig:
    """Settings of the node around the detector (mirrored one-to-one as ROS parameters and YAML)."""

    image_topic: str = "image"
    image_transport: str = "raw"
    camera_info_topic: str = "camera_info"
    odometry_topic: str = "odometry"
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    width: int = 0
    height: int = 0
    valid_rows: int = 0
    body_t_camera: Extrinsic = field(default_factory=Extrinsic)
    vocabulary_path: str = ""
    weights_path: str = ""
    keyframe_distance_m: float = 0.5
    pairing_tolerance_s: float = 0.05
    pairing_queue_size: int = 100
    pairing_max_age_s: float = 1.0
    queue_size: int = 8
    map_path: str = ""
    feature_cache_size: int = 16
    device: str = "cpu"
    num_threads: int = 0
    diagnostics_period_s: float = 1.0


_MAX = 1e9
#: description and range of every parameter (DetectorConfig and DetectorNodeConfig)
SPECS: dict[str, ParamSpec] = {
    # detector
    "extractor": ParamSpec("local feature extractor", choices=("xfeat", "orb", "sift", "aliked", "disk")),
    "max_keypoints": ParamSpec("keypoints per image", 16, 16384),
    "image_width": ParamSpec("width images are resized to before extraction (px)", 32, 4096),
    "image_height": ParamSpec("height images are resized to before extraction (px)", 32, 4096),
    "retrieval.retrieval_ratio": ParamSpec("VLAD neighbourhood as a fraction of the map", 0.0, 1.0),
    "retrieval.min_neighbours": ParamSpec("neighbourhood floor (keyframes)", 1, 10000),
    "retrieval.max_neighbours": ParamSpec("neighbourhood cap (keyframes)", 1, 10000),
    "retrieval.exclude_recent": ParamSpec(
        "keyframes just before the query that are never candidates", 0, 1000000
    ),
    "retrieval.exclude_recent_s": ParamSpec(
        "seconds before the query whose keyframes are never candidates", 0.0, _MAX
    ),
    "verification.method": ParamSpec(
        "robust estimator of the fundamental matrix", choices=("magsac", "ransac")
    ),
    "verification.threshold_px": ParamSpec("RANSAC inlier threshold (px)", 0.1, 100.0),
    "verification.confidence": ParamSpec("RANSAC confidence", 0.5, 0.999999),
    "verification.max_iterations": ParamSpec("RANSAC iterations", 10, 1000000),
    "verification.min_matches": ParamSpec("mutual matches needed to try a fundamental matrix", 8, 100000),
    "verification.cosine_threshold": ParamSpec(
        "mutual-match cosine threshold (float descriptors)", -1.0, 1.0
    ),
    "verification.ratio_threshold": ParamSpec("Lowe ratio for euclidean descriptors (0 = off)", 0.0, 1.0),
    "verification.hamming_threshold": ParamSpec("largest Hamming distance of an ORB match", 0, 256),
    "verification.min_inlier_ratio": ParamSpec("inlier ratio a verified loop needs", 0.0, 1.0),
    "scorer": ParamSpec("clique scorer", choices=("loopgnn", "pair-netvlad", "xfeat-ransac", "vlad")),
    "score_threshold": ParamSpec("candidates scoring at least this are verified", 0.0, 1.0),
    "max_verifications": ParamSpec("most candidates verified per keyframe (0 = no limit)", 0, 10000),
    "accept_unverified": ParamSpec("report scores without verification (evaluation only)"),
    "max_closures": ParamSpec("accepted loops kept per keyframe, most inliers first (0 = all)", 0, 10000),
    "max_rotation_deg": ParamSpec(
        "reject loops whose estimated rotation exceeds this (deg; 0 = no limit)", 0.0, 180.0
    ),
    # node
    "image_topic": ParamSpec("image topic (raw: sensor_msgs/Image; compressed: <topic>/compressed)"),
    "image_transport": ParamSpec("image transport", choices=("raw", "compressed")),
    "camera_info_topic": ParamSpec("sensor_msgs/CameraInfo topic (used when fx is 0)"),
    "odometry_topic": ParamSpec("nav_msgs/Odometry topic of the odometry front-end"),
    "fx": ParamSpec("focal length x at the raw image size (0 = from CameraInfo)", 0.0, _MAX),
    "fy": ParamSpec("focal length y at the raw image size (0 = from CameraInfo)", 0.0, _MAX),
    "cx": ParamSpec("principal point x at the raw image size", 0.0, _MAX),
    "cy": ParamSpec("principal point y at the raw image size", 0.0, _MAX),
    "width": ParamSpec("raw image width the intrinsics refer to (0 = from the image)", 0, 100000),
    "height": ParamSpec("raw image height the intrinsics refer to (0 = from the image)", 0, 100000),
    "valid_rows": ParamSpec("rows at and below this raw row are blanked, e.g. a hood (0 = none)", 0, 100000),
    "body_t_camera.x": ParamSpec("camera position x in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.y": ParamSpec("camera position y in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.z": ParamSpec("camera position z in the body frame (m)", -_MAX, _MAX),
    "body_t_camera.roll_deg": ParamSpec("camera optical frame roll in the body frame (deg)", -360.0, 360.0),
    "body_t_camera.pitch_deg": ParamSpec("camera optical frame pitch in the body frame (deg)", -360.0, 360.0),
    "body_t_camera.yaw_deg": ParamSpec("camera optical frame yaw in the body frame (deg)", -360.0, 360.0),
    "vocabulary_path": ParamSpec("VLAD vocabulary .npz (empty = the shipped one of the extractor)"),
    "weights_path": ParamSpec("scorer checkpoint .pt (empty = the shipped one)"),
    "keyframe_distance_m": ParamSpec("odometry path length between keyframes (m)", 0.001, _MAX),
    "pairing_tolerance_s": ParamSpec("largest image/odometry stamp difference of a pair (s)", 0.0, 10.0),
    "pairing_queue_size": ParamSpec("messages kept per stream while pairing", 1, 100000),
    "pairing_max_age_s": ParamSpec(
        "decide an image once it is this much older than the newest stamp (s)", 0.0, 60.0
    ),
    "queue_size": ParamSpec("keyframes waiting for the detector; the oldest is dropped when full", 1, 100000),
    "map_path": ParamSpec("SQLite map file (empty = in memory); an existing map is reloaded"),
    "feature_cache_size": ParamSpec("keyframes whose local features stay in RAM (LRU)", 0, 100000),
    "device": ParamSpec("torch device of the extractor and scorer (cpu, cuda, cuda:0)"),
    "num_threads": ParamSpec("torch and BLAS CPU threads (0 = library defaults)", 0, 1024),
    "diagnostics_period_s": ParamSpec("period of /diagnostics (s)", 0.05, 3600.0),
}


class DropOldestQueue(Generic[T]):
    """Thread-safe bounded FIFO: when full, the oldest item is dropped so the newest always gets in.

    The detector therefore works on the freshest keyframes when it falls behind, in time order.
    """

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"queue size must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self.dropped = 0
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: T) -> bool:
        """Append an item; return False if an older item had to be dropped for it."""
        with self._cond:
            dropped = len(self._items) >= self.maxsize
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()
            return not dropped

    def get(self, timeout: float | None = None) -> T | None:
        """Return the oldest item, waiting up to ``timeout`` s; None on timeout or once closed and empty."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Wake every waiting consumer; later gets return what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        """Return the number of queued items."""
        with self._cond:
            return len(self._items)


def build_detector(
    config: DetectorConfig, node_config: DetectorNodeConfig, intrinsics: CameraIntrinsics
) -> LoopDetector:
    """Load the extractor, vocabulary, scorer and map the parameters name and build the detector.

    Raises:
        FileNotFoundError: if the vocabulary file does not exist.
        loopgnn_ros.core.store.MapStoreError: if the map file is corrupt or from another setup.
    """
    from pathlib import Path

    from loopgnn_ros.core.features import create_extractor
    from loopgnn_ros.core.scoring import create_scorer
    from loopgnn_ros.core.store import MapStore
    from loopgnn_ros.core.vlad import VladVocabulary, shipped_vocabulary_path

    if node_config.num_threads > 0:
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(node_config.num_threads)
        threadpool_limits(node_config.num_threads)  # BLAS too: threaded small products crawl under load
    vocab_path = Path(node_config.vocabulary_path) if node_config.vocabulary_path else None
    vocab_path = vocab_path or shipped_vocabulary_path(config.extractor)
    if not vocab_path.is_file():
        raise FileNotFoundError(
            f"no VLAD vocabulary at {vocab_path}: fit one with `loopgnn fit-vocab` and set vocabulary_path"
        )
    vocabulary = VladVocabulary.load(vocab_path)
    extractor = create_extractor(
        config.extractor, max_keypoints=config.max_keypoints, device=node_config.device
    )
    scorer = create_scorer(config.scorer, node_config.weights_path or None, node_config.device)
    store = MapStore(node_config.map_path or None, cache_size=node_config.feature_cache_size)
    return LoopDetector(config, intrinsics, extractor, vocabulary, scorer, store)


@dataclass(frozen=True)
class _Work:
    stamp_ns: int
    pose: npt.NDArray[np.float64]
    covariance: npt.NDArray[np.float64]
    frame_id: str
    child_frame_id: str
    image_msg: Any


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if values else 0.0


def _make_node_class() -> type:
    """Return the node class (built lazily so that importing this module needs no rclpy)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point
    from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
    from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
    from nav_msgs.msg import Odometry
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker, MarkerArray

    import msg_adapters as ma
    from loopgnn_ros.core.image import prepare_image
    from loopgnn_ros.core.keyframes import KeyframeSelector
    from loopgnn_ros.core.sync import ApproximateTimePairer

    class DetectorNode(Node):  # type: ignore[misc]
        """rclpy node around a :class:`LoopDetector`."""

        def __init__(self, **kwargs: Any) -> None:
            super().__init__("detector", **kwargs)
            declare_parameters(self, [DetectorConfig(), DetectorNodeConfig()], SPECS)
            self.config: DetectorConfig = read_parameters(self, DetectorConfig, SPECS)
            self.node_config: DetectorNodeConfig = read_parameters(self, DetectorNodeConfig, SPECS)
            nc = self.node_config
            self.body_t_camera = nc.body_t_camera.matrix()
            self._raw_intrinsics: CameraIntrinsics | None = None
            if nc.fx > 0 and nc.fy > 0 and nc.width > 0 and nc.height > 0:
                self._raw_intrinsics = CameraIntrinsics(nc.fx, nc.fy, nc.cx, nc.cy, nc.width, nc.height)
            placeholder = CameraIntrinsics(
                1.0, 1.0, 0.0, 0.0, self.config.image_width, self.config.image_height
            )
            self.detector = build_detector(self.config, nc, self._prepared(placeholder))
            self._positions: dict[int, npt.NDArray[np.float64]] = {
                kf.id: kf.pose[:3, 3].copy() for kf in self.detector.store.keyframes()
            }
            self._edges: list[tuple[int, int]] = [
                (c.query_id, c.match_id) for c in self.detector.store.closures()
            ]
            self._frame_id = "odom"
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
            self.closures_done = len(self._edges)
            self.latency: dict[str, deque[float]] = {s: deque(maxlen=1000) for s in STAGES}
            self._lock = threading.Lock()

            reliable = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE
            )
            self.pub_keyframes = self.create_publisher(KeyframeMsg, "~/keyframes", reliable)
            self.pub_closures = self.create_publisher(LoopClosureMsg, "~/loop_closures", reliable)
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
            self._running = True
            self._worker = threading.Thread(target=self._work_loop, name="detector-worker", daemon=True)
            self._worker.start()
            self.get_logger().info(
                f"detector ready: scorer {self.detector.scorer.name}, extractor {self.config.extractor}, "
                f"{len(self.detector)} keyframes in the map, image {nc.image_topic} ({nc.image_transport})"
            )

        # --------------------------------------------------------------- intrinsics
        def _prepared(self, raw: CameraIntrinsics) -> CameraIntrinsics:
            return raw.scaled(self.config.image_width, self.config.image_height)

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
            self._push("odometry", stamp, (pose, msg.header.frame_id, msg.child_frame_id))

        def _push(self, stream: str, stamp: int, item: Any) -> None:
            before = self.pairer.stats.out_of_order[stream]
            matches = self.pairer.push(stream, stamp, item)
            if self.pairer.stats.out_of_order[stream] > before:
                self._skip(f"out-of-order {stream} stamp", f"stamp {stamp} ns is not newer than the last one")
            for match in matches:
                pose, frame_id, child = match.items["odometry"]
                if not self.selector.offer(match.stamp_ns, pose.pose):
                    continue
                work = _Work(
                    match.stamp_ns, pose.pose, pose.covariance, frame_id, child, match.items["image"]
                )
                if not self.queue.put(work):
                    self.get_logger().warning(
                        f"detector behind: dropped a keyframe ({self.queue.dropped} so far)"
                    )

        # --------------------------------------------------------------- work
        def _work_loop(self) -> None:
            while self._running:
                work = self.queue.get(timeout=0.2)
                if work is None:
                    continue
                try:
                    self._process(work)
                except Exception as exc:  # keep the node alive whatever one keyframe does
                    self._skip("processing error", f"{type(exc).__name__}: {exc}")

        def _process(self, work: _Work) -> None:
            if self._raw_intrinsics is None:
                self._skip("no camera intrinsics yet", "waiting for CameraInfo or fx/fy/cx/cy parameters")
                return
            try:
                image = ma.decode_image_msg(work.image_msg)
            except ValueError as exc:
                self._skip("bad image", str(exc))
                return
            raw = self._raw_intrinsics
            if self.node_config.width <= 0 and (image.shape[1], image.shape[0]) != (raw.width, raw.height):
                self._skip("image size differs from camera_info", f"{image.shape[1]}x{image.shape[0]}")
                return
            valid = self.node_config.valid_rows or None
            prepared = prepare_image(
                image, self.config.image_width, self.config.image_height, valid_rows=valid
            )
            self.detector.intrinsics = self._prepared(raw)
            keyframe = Keyframe(self.detector.next_id, work.stamp_ns, work.pose, work.covariance)
            result = self.detector.process(keyframe, prepared)
            self._frame_id = work.frame_id or self._frame_id
            self._publish(keyframe, work, result)

        def _publish(self, keyframe: Keyframe, work: _Work, result: DetectionResult) -> None:
            self.pub_keyframes.publish(ma.keyframe_to_msg(keyframe, work.frame_id, work.child_frame_id))
            self._positions[keyframe.id] = keyframe.pose[:3, 3].copy()
            for closure in result.closures:
                self.pub_closures.publish(ma.loop_closure_to_msg(closure, work.frame_id, self.body_t_camera))
                self._edges.append((closure.query_id, closure.match_id))
                self.get_logger().info(
                    f"loop {closure.query_id} -> {closure.match_id}: score {closure.score:.2f}, "
                    f"inliers {closure.inliers} ({closure.inlier_ratio:.2f})"
                )
            with self._lock:
                self.keyframes_done += 1
                self.closures_done += len(result.closures)
                for stage, value in result.timings_ms.items():
                    self.latency.setdefault(stage, deque(maxlen=1000)).append(value)
            if result.closures:
                self.pub_markers.publish(self._markers(Marker, MarkerArray, Point))

        def _markers(self, marker_cls: Any, array_cls: Any, point_cls: Any) -> Any:
            marker = marker_cls()
            marker.header.frame_id = self._frame_id
            marker.header.stamp = self.get_clock().now().to_msg()
            marker.ns = "loop_closures"
            marker.id = 0
            marker.type = marker_cls.LINE_LIST
            marker.action = marker_cls.ADD
            marker.pose.orientation.w = 1.0
            marker.scale.x = 0.1
            marker.color.r, marker.color.g, marker.color.b, marker.color.a = 1.0, 0.2, 0.2, 1.0
            for query_id, match_id in self._edges:
                for kf in (query_id, match_id):
                    p = self._positions.get(kf)
                    if p is None:
                        break
                    marker.points.append(point_cls(x=float(p[0]), y=float(p[1]), z=float(p[2])))
            if len(marker.points) % 2:
                marker.points.pop()
            array = array_cls()
            array.markers.append(marker)
            return array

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
            response.success = True
            response.message = f"saved {len(store)} keyframes to {store.path}"
            return response

        def diagnostics_values(self) -> dict[str, str]:
            """Return the key/values of the detector's diagnostic status."""
            with self._lock:
                values = {
                    "keyframes": str(self.keyframes_done),
                    "map_keyframes": str(len(self.detector)),
                    "loop_closures": str(self.closures_done),
                    "queue_depth": str(len(self.queue)),
                    "dropped_keyframes": str(self.queue.dropped),
                    "pairing_unmatched": str(self.pairer.stats.unmatched),
                    "skipped_total": str(sum(self.skipped.values())),
                }
                for reason, count in sorted(self.skipped.items()):
                    values[f"skipped: {reason}"] = str(count)
                for stage, samples in self.latency.items():
                    window = list(samples)
                    values[f"latency_{stage}_ms_mean"] = f"{float(np.mean(window)) if window else 0.0:.2f}"
                    if stage == "total":
                        values["latency_total_ms_p50"] = f"{_percentile(window, 50):.2f}"
                        values["latency_total_ms_p95"] = f"{_percentile(window, 95):.2f}"
            return values

        def _publish_diagnostics(self) -> None:
            values = self.diagnostics_values()
            status = DiagnosticStatus()
            status.name = f"{self.get_name()}: loop closure detector"
            status.hardware_id = "loopgnn_ros"
            problems = int(values["dropped_keyframes"]) + int(values["skipped_total"])
            status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
            status.message = "running" if not problems else "running; dropped or skipped inputs (see values)"
            status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            array.status = [status]
            self.pub_diag.publish(array)

        def shutdown(self) -> None:
            """Finish the queued keyframes' work loop, then flush and close the map."""
            self._running = False
            self.queue.close()
            self._worker.join(timeout=30.0)
            self.detector.store.close()

    return DetectorNode


def create_node(**kwargs: Any) -> Any:
    """Create a detector node (rclpy must be initialised)."""
    return _make_node_class()(**kwargs)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the ``detector`` console script (the ros2/demos ``main()`` idiom)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    args = list(sys.argv if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] %(name)s: %(message)s")
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = create_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        logging.getLogger("detector").error("cannot start the detector: %s", exc)
        code = 2
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)
