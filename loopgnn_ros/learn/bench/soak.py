"""Soak run: a long synthetic drive with revisits through the live detector and pose graph nodes.

The world is a textured cylinder wall around a circular drive; the camera looks along the direction of
travel, so neighbouring keyframes see the wall with parallax, and every lap revisits the places of the
earlier laps from a lane 0.3 m aside, half a place out of phase. ``places`` keyframes make one lap, every
frame is a keyframe, the odometry drifts (2 % scale, 0.1 deg of yaw per keyframe), and the nodes run on a
private ROS domain (the test fixtures' lock scheme): the detector in this process, beside a feeder that
publishes odometry and images over DDS, and the pose graph in its own process (as deployed: its gtsam work
holds the GIL and would slow the detector in one process), both with their map files. The feeder waits for
each keyframe before the next (the run measures growth, not overload). Every ``sample_every`` keyframes it
samples the RSS of the detector's process (after ``malloc_trim``) and of the pose graph's, the detector's
latency over the last ``sample_every`` keyframes, the queue depths and the pose graph's update time (from
its ``/diagnostics``); least-squares slopes over the samples after the first give the growth.

Small images (``image_size``, default 128 px, ``max_keypoints`` 256) keep a 10,000-keyframe run within
reach of a small machine. What that leaves out: the extraction and verification cost at 512 px and 2048
keypoints (per keyframe, and flat in the map size: ``loopgnn bench`` measures them) and the larger feature
blobs on disk.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["REDUCED_POSE_GRAPH", "SoakConfig", "cylinder_view", "format_soak", "run_soak", "slope"]

_LOG = logging.getLogger(__name__)


#: the pose graph settings for a long run on one map: revisits merge, loops the graph already implies stay out
REDUCED_POSE_GRAPH = ("reduce_graph:=true", "loop_redundancy_hops:=2")


@dataclass(frozen=True)
class SoakConfig:
    """How long and how big the soak run is (see the module docstring)."""

    keyframes: int = 10_000
    places: int = 60
    sample_every: int = 100
    image_size: int = 128
    max_keypoints: int = 256
    scorer: str = "loopgnn"
    seed: int = 0
    keyframe_timeout_s: float = 60.0
    settle_timeout_s: float = 600.0
    workdir: Path | None = None
    #: ``name:=value`` parameters of the pose graph node: by default the reduced graph a long run needs
    pose_graph_params: tuple[str, ...] = REDUCED_POSE_GRAPH

    def __post_init__(self) -> None:
        if self.keyframes < 1 or self.places < 8 or self.sample_every < 1:
            raise ValueError("need keyframes >= 1, places >= 8 and sample_every >= 1")
        if not 32 <= self.image_size <= 4096:
            raise ValueError(f"image_size must be in [32, 4096], got {self.image_size}")


_RADIUS_M, _WALL_M, _WALL_HEIGHT_M = 3.0, 6.0, 4.0


def _texture(seed: int, width: int = 1536, height: int = 160) -> npt.NDArray[np.uint8]:
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.resize((rng.random((height // 8, width // 8, 3)) * 255).astype(np.uint8), (width, height))
    for _ in range(900):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y, size = int(rng.integers(0, width)), int(rng.integers(0, height)), int(rng.integers(4, 24))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + size, y + int(rng.integers(4, 24))), color, -1)
        else:
            cv2.circle(img, (x, y), size // 2, color, -1)
    return np.asarray(img, dtype=np.uint8)


_LANES = 3  # laps alternate between three circles 0.3 m apart, half a place out of phase


def _body_pose(keyframe: int, places: int) -> npt.NDArray[np.float64]:
    """Return the true ``T_world_body`` of a keyframe (body x along the direction of travel).

    Lap ``L`` drives the circle of radius ``R + 0.3 (L mod 3 - 1)`` m, shifted by half a place on odd
    laps: a revisit is near an earlier keyframe (a true loop) but never at the same point, as in a real
    drive (and a scale-free loop between two coincident cameras would have no direction).
    """
    lap, place = divmod(keyframe, places)
    a = 2 * np.pi * (place + 0.5 * (lap % 2)) / places
    radius = _RADIUS_M + 0.3 * (lap % _LANES - 1)
    yaw = a + np.pi / 2
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = [radius * np.cos(a), radius * np.sin(a), 0.0]
    return pose


def _drifted(
    previous_odom: npt.NDArray[np.float64],
    previous: npt.NDArray[np.float64],
    current: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Return the odometry pose after ``previous -> current``: 2 % scale error and 0.1 deg of yaw drift."""
    delta = np.linalg.inv(previous) @ current
    delta[:3, 3] *= 1.02
    c, s = np.cos(np.radians(0.1)), np.sin(np.radians(0.1))
    delta[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ delta[:3, :3]
    return previous_odom @ delta


def cylinder_view(
    texture: npt.NDArray[np.uint8], body: npt.NDArray[np.float64], size: int
) -> npt.NDArray[np.uint8]:
    """Render the wall as seen by a forward camera (focal ``0.6 size``) at body pose ``body``."""
    import cv2

    f, c = 0.6 * size, size / 2.0
    u, v = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64))
    rays = np.stack([np.ones_like(u), -(u - c) / f, -(v - c) / f], axis=-1)  # body axes: x fwd, y left, z up
    d = rays @ body[:3, :3].T
    p = body[:3, 3]
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2 * (p[0] * d[..., 0] + p[1] * d[..., 1])
    t = (-b + np.sqrt(b * b - 4 * a * (p[0] ** 2 + p[1] ** 2 - _WALL_M**2))) / (2 * a)
    hit = p + t[..., None] * d
    height, width = texture.shape[:2]
    map_x = (np.arctan2(hit[..., 1], hit[..., 0]) / (2 * np.pi) % 1.0) * width
    map_y = (0.5 - hit[..., 2] / _WALL_HEIGHT_M) * height
    view = cv2.remap(
        texture,
        map_x.astype(np.float32),
        map_y.astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )
    return np.asarray(view, dtype=np.uint8)


def slope(x: list[float], y: list[float]) -> float:
    """Return the least-squares slope of ``y`` over ``x`` (0 for fewer than two points)."""
    if len(x) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), 1)[0])


def run_soak(config: SoakConfig) -> dict[str, Any]:
    """Run the soak (see the module docstring) and return its figures, slopes and samples.

    Raises:
        RuntimeError: if the nodes do not come up.
    """
    from loopgnn_ros.learn.bench.live import free_domain

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # before rclpy.init: stay local
    with tempfile.TemporaryDirectory(prefix="loopgnn_soak_") as tmp, free_domain() as domain:
        workdir = config.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        return _SoakRun(config, workdir, domain).run()


class _SoakRun:
    """The nodes, the feeder and the sampling of one soak run."""

    def __init__(self, config: SoakConfig, workdir: Path, domain: int) -> None:
        self.config = config
        self.workdir = workdir
        self.domain = domain
        self.samples: list[dict[str, float]] = []
        self.graph_status: dict[str, str] = {}

    def _detector_params(self) -> list[Any]:
        from rclpy.parameter import Parameter

        cfg, size = self.config, self.config.image_size
        values: dict[str, Any] = {
            "scorer": cfg.scorer,
            "max_keypoints": cfg.max_keypoints,
            "image_width": size,
            "image_height": size,
            "fx": 0.6 * size,
            "fy": 0.6 * size,
            "cx": size / 2.0,
            "cy": size / 2.0,
            "width": size,
            "height": size,
            "image_topic": "/soak/image",
            "odometry_topic": "/soak/odom",
            "map_path": str(self.workdir / "soak_map.db"),
            "keyframe_distance_m": 0.001,
            "queue_size": 100,
            "num_threads": 1,
            "diagnostics_period_s": 5.0,
        }
        return [Parameter(k, value=v) for k, v in values.items()]

    def run(self) -> dict[str, Any]:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from loopgnn_ros.nodes.detector_node import DetectorNode

        context = Context()
        rclpy.init(context=context, domain_id=self.domain)
        nodes: list[Any] = []
        self.graph = self._start_pose_graph()
        try:
            self.detector = DetectorNode(context=context, parameter_overrides=self._detector_params())
            nodes.append(self.detector)
            self.feeder = rclpy.create_node("soak_feeder", context=context)
            self.feeder.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
            nodes.append(self.feeder)
            self.executor = SingleThreadedExecutor(context=context)
            for node in nodes:
                self.executor.add_node(node)
            return self._drive()
        finally:
            for node in reversed(nodes):
                if hasattr(node, "shutdown"):
                    node.shutdown()
                node.destroy_node()
            context.try_shutdown()
            self._stop_pose_graph()

    def _start_pose_graph(self) -> subprocess.Popen[bytes]:
        code = "from loopgnn_ros.nodes.pose_graph_node import main; main()"
        args = ["-p", f"map_path:={self.workdir / 'soak_graph.db'}", "-p", "publish_tf:=false"]
        args += ["-p", f"trajectory_path:={self.workdir / 'soak_trajectory.tum'}"]
        for param in self.config.pose_graph_params:
            args += ["-p", param]
        env = {**os.environ, "ROS_DOMAIN_ID": str(self.domain)}
        with (self.workdir / "soak_pose_graph.log").open("wb") as log:
            return subprocess.Popen(
                [sys.executable, "-c", code, "--ros-args", *args], env=env, stdout=log, stderr=log
            )

    def _stop_pose_graph(self) -> None:
        if self.graph.poll() is None:
            self.graph.send_signal(signal.SIGINT)
            try:
                self.graph.wait(timeout=120)
            except subprocess.TimeoutExpired:
                self.graph.kill()
                self.graph.wait()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if "pose graph" in status.name:
                self.graph_status = {kv.key: kv.value for kv in status.values}

    def _graph_value(self, key: str) -> float:
        return float(self.graph_status.get(key, "0") or 0)

    def _spin_until(self, predicate: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.005)
        return True

    def _drive(self) -> dict[str, Any]:
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        import msg_adapters as ma

        cfg = self.config
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        pub_image = self.feeder.create_publisher(Image, "/soak/image", qos)
        pub_odom = self.feeder.create_publisher(Odometry, "/soak/odom", qos)
        ready = self._spin_until(
            lambda: (
                pub_image.get_subscription_count() > 0
                and self.detector.pub_keyframes.get_subscription_count() > 0
                and bool(self.graph_status)
            ),
            120.0,
        )
        if not ready:
            raise RuntimeError("the soak's detector and pose graph did not connect")
        texture = _texture(cfg.seed)
        variants = 2 * _LANES * cfg.places  # laps repeat after lcm(2, lanes) = 6 laps
        truth = [_body_pose(k, cfg.places) for k in range(min(variants, cfg.keyframes))]
        views = [cylinder_view(texture, pose, cfg.image_size) for pose in truth]
        odom = truth[0]
        rng = np.random.default_rng(cfg.seed)
        t0, dt = 1_000_000_000_000, 100_000_000
        started = time.perf_counter()
        self.sent: list[tuple[int, npt.NDArray[np.float64], npt.NDArray[np.float64]]] = []
        for k in range(cfg.keyframes):
            variant, stamp = k % variants, t0 + k * dt
            if k:
                odom = _drifted(odom, truth[(k - 1) % variants], truth[variant])
            noise = rng.integers(-4, 5, views[variant].shape)
            image = np.clip(views[variant].astype(np.int16) + noise, 0, 255).astype(np.uint8)
            pub_odom.publish(ma.stamped_pose_to_odometry(_stamped(stamp, odom)))
            self.sent.append((stamp, truth[variant], odom))
            pub_image.publish(ma.array_to_image_msg(image, stamp_ns=stamp, frame_id="camera"))
            self._spin_until(lambda k=k: self._handled() > k, cfg.keyframe_timeout_s)
            if (k + 1) % cfg.sample_every == 0:
                self._sample(k + 1, time.perf_counter() - started)
        done = self.detector.keyframes_done
        self._spin_until(lambda: self._graph_value("keyframes") >= done, self.config.settle_timeout_s)
        elapsed = time.perf_counter() - started
        return {**self._result(elapsed), **self._accuracy()}

    def _accuracy(self) -> dict[str, Any]:
        """Return the ATE of the pose graph's trajectory (its ``~/save_trajectory``) and of the odometry."""
        from std_srvs.srv import Trigger

        client = self.feeder.create_client(Trigger, "/pose_graph/save_trajectory")
        if not client.wait_for_service(timeout_sec=30.0):
            return {"pose_graph_ate_m": None, "odometry_ate_m": None}
        future = client.call_async(Trigger.Request())
        self._spin_until(future.done, 300.0)
        path = self.workdir / "soak_trajectory.tum"
        if not future.done() or not path.exists():
            return {"pose_graph_ate_m": None, "odometry_ate_m": None}
        rows = np.atleast_2d(np.loadtxt(path))
        truth = {stamp: pose[:3, 3] for stamp, pose, _ in self.sent}
        odom = {stamp: pose[:3, 3] for stamp, _, pose in self.sent}
        stamps = [round(float(t) * 1e9) for t in rows[:, 0]]
        found = [(i, s) for i, s in enumerate(stamps) if s in truth]
        est = np.array([rows[i, 1:4] for i, _ in found])
        gt = np.array([truth[s] for _, s in found])
        drift = np.array([odom[s] for _, s in found])

        def rms(a: npt.NDArray[np.float64]) -> float:
            return round(float(np.sqrt(np.mean(np.sum((a - gt) ** 2, axis=1)))), 4)

        return {"pose_graph_ate_m": rms(est), "odometry_ate_m": rms(drift), "pose_graph_poses": len(found)}

    def _handled(self) -> int:
        det = self.detector
        return det.keyframes_done + det.queue.dropped + sum(det.skipped.values())

    def _sample(self, keyframes: int, elapsed_s: float) -> None:
        from loopgnn_ros.learn.bench.runner import rss_bytes

        det = self.detector
        with det._lock:
            latency = list(det.latency["total"])[-self.config.sample_every :]
        self.samples.append(
            {
                "keyframes": keyframes,
                "elapsed_s": round(elapsed_s, 2),
                "rss_kb": rss_bytes() // 1024,
                "latency_ms_p50": round(float(np.median(latency)) if latency else 0.0, 3),
                "latency_ms_mean": round(float(np.mean(latency)) if latency else 0.0, 3),
                "queue_depth": len(det.queue),
                "pose_graph_rss_kb": _rss_kb(self.graph.pid),
                "pose_graph_queue": self._graph_value("queued_loops") + self._graph_value("queued_keyframes"),
                "pose_graph_keyframes": self._graph_value("keyframes"),
                "pose_graph_update_ms_p50": self._graph_value("update_ms_p50"),
                "loop_closures": det.closures_done,
            }
        )
        _LOG.info("soak: %s", self.samples[-1])

    def _result(self, elapsed_s: float) -> dict[str, Any]:
        det = self.detector
        fit = self.samples[1:] if len(self.samples) >= 3 else self.samples  # the first sample is warm-up
        x = [float(s["keyframes"]) for s in fit]

        def per_1000(key: str) -> float:
            return round(1000.0 * slope(x, [float(s[key]) for s in fit]), 4)

        files = [self.workdir / name for name in ("soak_map.db", "soak_map.db-wal")]
        return {
            "keyframes": self.config.keyframes,
            "processed": det.keyframes_done,
            "dropped_keyframes": det.queue.dropped,
            "skipped": int(sum(det.skipped.values())),
            "map_keyframes": len(det.detector),
            "pose_graph_keyframes": int(self._graph_value("keyframes")),
            "loop_closures": det.closures_done,
            "pose_graph_loops": int(self._graph_value("loops")),
            "pose_graph_loops_rejected": int(self._graph_value("loops_rejected")),
            "pose_graph_dropped_loops": int(self._graph_value("dropped_loops")),
            "pose_graph_variables": int(self._graph_value("variables")),
            "pose_graph_params": list(self.config.pose_graph_params),
            "image_size": self.config.image_size,
            "max_keypoints": self.config.max_keypoints,
            "scorer": self.config.scorer,
            "places_per_lap": self.config.places,
            "elapsed_s": round(elapsed_s, 1),
            "map_bytes": sum(p.stat().st_size for p in files if p.exists()),
            "rss_kb_per_keyframe": round(slope(x, [float(s["rss_kb"]) for s in fit]), 4),
            "pose_graph_rss_kb_per_keyframe": round(
                slope(x, [float(s["pose_graph_rss_kb"]) for s in fit]), 4
            ),
            "latency_ms_per_1000_keyframes": per_1000("latency_ms_p50"),
            "pose_graph_update_ms_per_1000_keyframes": per_1000("pose_graph_update_ms_p50"),
            "queue_depth_per_1000_keyframes": per_1000("queue_depth"),
            "samples": self.samples,
        }


def _rss_kb(pid: int) -> int:
    """Return the resident set size of another process in KB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return 0
    return 0


def _stamped(stamp_ns: int, pose: npt.NDArray[np.float64]) -> Any:
    from loopgnn_ros.core.types import StampedPose

    return StampedPose(stamp_ns, pose)


def format_soak(result: dict[str, Any]) -> str:
    """Return the soak figures as report lines."""
    first, last = (result["samples"][0], result["samples"][-1]) if result["samples"] else ({}, {})
    return "\n".join(
        [
            f"soak: {result['processed']} of {result['keyframes']} keyframes in {result['elapsed_s']} s "
            f"({result['image_size']} px, {result['max_keypoints']} keypoints, scorer {result['scorer']}), "
            f"{result['loop_closures']} loop closures, {result['dropped_keyframes']} dropped",
            f"soak: RSS {first.get('rss_kb', 0)} -> {last.get('rss_kb', 0)} KB, "
            f"slope {result['rss_kb_per_keyframe']} KB per keyframe",
            f"soak: latency p50 {first.get('latency_ms_p50', 0)} -> {last.get('latency_ms_p50', 0)} ms, "
            f"slope {result['latency_ms_per_1000_keyframes']} ms per 1000 keyframes",
            f"soak: pose graph update p50 {first.get('pose_graph_update_ms_p50', 0)} -> "
            f"{last.get('pose_graph_update_ms_p50', 0)} ms, {result['pose_graph_keyframes']} keyframes, "
            f"{result['pose_graph_loops']} loops, {result['pose_graph_dropped_loops']} dropped, "
            f"{result.get('pose_graph_variables', 0)} variables "
            f"({' '.join(result.get('pose_graph_params', [])) or 'defaults'})",
            f"soak: ATE {result.get('pose_graph_ate_m')} m optimised, "
            f"{result.get('odometry_ate_m')} m odometry",
        ]
    )
