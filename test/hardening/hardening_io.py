"""Shared helpers of the hardening tests: a panorama world, a small vocabulary, detector I/O over DDS."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "nodes"))
from panorama import CROP, WIDTH, circle_pose, panorama, view

__all__ = [
    "CROP",
    "DETECTOR_CODE",
    "REPO",
    "DetectorIo",
    "circle_pose",
    "detector_args",
    "detector_params",
    "fit_vocabulary",
    "lap_column",
    "panorama",
    "proc_rss_kb",
    "view",
]

REPO = Path(__file__).resolve().parents[2]
DETECTOR_CODE = "from loopgnn_ros.nodes.detector_node import main; main()"
RADIUS = 1.6


def lap_column(step: float, steps_per_lap: int) -> float:
    """Return the panorama column seen after ``step`` steps of a lap."""
    return (step % steps_per_lap) * WIDTH / steps_per_lap


def fit_vocabulary(path: Path, pano: np.ndarray) -> Path:
    """Fit an 8-cluster XFeat vocabulary on views of the panorama and save it to ``path``."""
    import torch

    from loopgnn_ros.core.features import create_extractor
    from loopgnn_ros.core.vlad import VladVocabulary

    torch.set_num_threads(1)
    extractor = create_extractor("xfeat", max_keypoints=512)
    descs = [extractor.extract(view(pano, c)).descriptors for c in range(0, WIDTH, 1024)]
    VladVocabulary.fit(descs, n_clusters=8, metric="cosine", extractor="xfeat").save(path)
    return path


def _param_values(vocabulary: Path, map_path: Path | None, **overrides: Any) -> dict[str, Any]:
    values: dict[str, Any] = {
        "scorer": "xfeat-ransac",
        "max_keypoints": 512,
        "max_verifications": 3,
        "retrieval.exclude_recent": 4,
        "vocabulary_path": str(vocabulary),
        "map_path": str(map_path) if map_path else "",
        "image_topic": "/cam/image",
        "camera_info_topic": "/cam/camera_info",
        "odometry_topic": "/odom",
        "keyframe_distance_m": 0.001,
        "queue_size": 100,
        "num_threads": 1,
        "diagnostics_period_s": 0.2,
    }
    values.update(overrides)
    return values


def detector_params(vocabulary: Path, map_path: Path | None, **overrides: Any) -> list[Any]:
    """Return rclpy parameter overrides of a small, fast detector."""
    from rclpy.parameter import Parameter

    return [Parameter(k, value=v) for k, v in _param_values(vocabulary, map_path, **overrides).items()]


def detector_args(vocabulary: Path, map_path: Path | None, **overrides: Any) -> list[str]:
    """Return ``python`` arguments starting the same detector as a separate process."""
    args = ["-c", DETECTOR_CODE, "--ros-args"]
    for name, value in _param_values(vocabulary, map_path, **overrides).items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ["-p", f"{name}:={text}" if text else f"{name}:=''"]
    return args


def proc_rss_kb(pid: int) -> int:
    """Return the resident set size of a process in KB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return 0
    return 0


class DetectorIo:
    """Test-side node: publishes camera, camera_info and odometry; records the detector's outputs."""

    def __init__(self, context: Any, name: str = "hardening_io") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        self.node = rclpy.create_node(name, context=context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_img = self.node.create_publisher(Image, "/cam/image", qos)
        self.pub_compressed = self.node.create_publisher(CompressedImage, "/cam/image/compressed", qos)
        self.pub_info = self.node.create_publisher(CameraInfo, "/cam/camera_info", qos)
        self.pub_odom = self.node.create_publisher(Odometry, "/odom", qos)
        self.keyframes: list[Any] = []
        self.closures: list[Any] = []
        self.diagnostics: list[dict[str, str]] = []
        kept = QoSProfile(  # the detector's kept history reaches this node too if it matches late
            depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.node.create_subscription(KeyframeMsg, "/detector/keyframes", self.keyframes.append, kept)
        self.node.create_subscription(LoopClosureMsg, "/detector/loop_closures", self.closures.append, kept)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)

    def _on_diag(self, msg: Any) -> None:
        for status in msg.status:
            if "detector" in status.name:
                self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def diag(self, key: str, default: int = 0) -> int:
        """Return an integer value of the latest detector diagnostics."""
        if not self.diagnostics:
            return default
        return int(float(self.diagnostics[-1].get(key, str(default))))

    def connected(self, compressed: bool = False) -> bool:
        """Return True once the detector subscribes to the camera and publishes keyframes."""
        image = self.pub_compressed if compressed else self.pub_img
        return (
            image.get_subscription_count() > 0
            and self.pub_odom.get_subscription_count() > 0
            and len(self.node.get_publishers_info_by_topic("/detector/keyframes")) > 0
        )

    def camera_info(self, stamp_ns: int) -> None:
        """Publish a camera_info of the panorama views."""
        import msg_adapters as ma
        from loopgnn_ros.core.types import CameraIntrinsics

        info = ma.intrinsics_to_camera_info(
            CameraIntrinsics(400.0, 400.0, 256.0, 256.0, CROP, CROP), stamp_ns, "cam"
        )
        self.pub_info.publish(info)

    def odometry(self, stamp_ns: int, pose: np.ndarray) -> None:
        """Publish an odometry message (the pose may be deliberately invalid)."""
        from nav_msgs.msg import Odometry

        import msg_adapters as ma

        odom = Odometry()
        odom.header = ma.make_header(stamp_ns, "odom")
        odom.child_frame_id = "base_link"
        if np.all(np.isfinite(pose)):
            odom.pose.pose = ma.matrix_to_pose_msg(pose)
        else:
            odom.pose.pose.position.x = float(pose[0, 3])
            odom.pose.pose.orientation.w = float(pose[3, 3]) if np.isfinite(pose[3, 3]) else float("nan")
        self.pub_odom.publish(odom)

    def image(self, stamp_ns: int, rgb: np.ndarray) -> Any:
        """Return (not publish) an rgb8 Image message."""
        import msg_adapters as ma

        return ma.array_to_image_msg(rgb, stamp_ns=stamp_ns, frame_id="cam")

    def frame(
        self, stamp_ns: int, pose: np.ndarray, rgb: np.ndarray, *, info: bool = True, compressed: bool = False
    ) -> None:
        """Publish camera_info, odometry and the image of one frame."""
        import msg_adapters as ma

        if info:
            self.camera_info(stamp_ns)
        self.odometry(stamp_ns, pose)
        if compressed:
            self.pub_compressed.publish(
                ma.array_to_compressed_msg(rgb, stamp_ns=stamp_ns, frame_id="cam", fmt="jpeg")
            )
        else:
            self.pub_img.publish(self.image(stamp_ns, rgb))

    def pause(self, spin_until: Any, seconds: float) -> None:
        """Spin this node for ``seconds``."""
        spin_until(self.node, lambda: False, seconds)

    def wait(self, spin_until: Any, predicate: Any, timeout_s: float) -> bool:
        """Spin until ``predicate`` holds or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        return bool(spin_until(self.node, predicate, max(deadline - time.monotonic(), 0.0)))
