"""Write a synthetic sequence to a bag that looks like the dataset's own recordings.

Topics, frame ids and camera come from the sequence's dataset config: the camera image (the config's
encoding, raw size at its ``synthetic_scale``), its camera_info on every frame, the drifting odometry (td2:
``odom`` -> ``base_link``; nclt: ``odom_link`` -> ``base_link``, as nclt2ros) and the exact ground truth
(td2: ``world``; nclt: ``ground_truth_link``), both nav_msgs/Odometry at twice the camera rate and stamped
a few milliseconds after the images, so readers must pair by time as with real bags.
The ``td2`` preset writes ROS 1, ``nclt`` ROS 2 (sqlite3, or mcap on request): the layout of the bags
``loopgnn convert nclt`` writes (nclt2ros' topics and frame ids, plus camera_info and header stamps).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.geometry import matrix_to_quaternion, quaternion_to_matrix
from loopgnn_ros.core.keyframes import select_keyframes
from loopgnn_ros.core.types import CameraIntrinsics, StampedPose
from loopgnn_ros.data.bags import CAMERA_INFO_TYPE, ODOMETRY_TYPE
from loopgnn_ros.data.datasets import DatasetConfig
from loopgnn_ros.data.labels import loop_label_matrix, loop_pairs
from loopgnn_ros.data.writer import BagWriter, bag_format_for

if TYPE_CHECKING:
    from loopgnn_ros.data.synth.generator import SynthFrame, SynthSequence

__all__ = [
    "GT_OFFSET_NS",
    "ODOM_OFFSET_NS",
    "RECENT_WINDOW",
    "SYNTH_INFO_KEY",
    "SYNTH_INFO_TOPIC",
    "SynthBagReport",
    "read_synth_info",
    "synth_info",
    "write_synth_bag",
]

#: a ``std_msgs/String`` with the generator settings as JSON, written once at the first frame (both formats)
SYNTH_INFO_TOPIC = "/loopgnn/synth_info"
#: the same JSON in a ROS 2 bag's ``metadata.yaml`` ``custom_data``
SYNTH_INFO_KEY = "loopgnn.synth"

_LOG = logging.getLogger(__name__)

#: odometry / ground-truth stamps lie this long after each image (and after each half frame interval)
ODOM_OFFSET_NS = 4_000_000
GT_OFFSET_NS = 2_000_000
#: keyframes just before a query that retrieval never considers (for the loop-pair count)
RECENT_WINDOW = 20
_ODOM_COV = np.diag([0.02, 0.02, 0.05, 0.002, 0.002, 0.005])
_GT_COV = np.diag([1e-6] * 3 + [1e-8] * 3)
_IMAGE_TYPE = "sensor_msgs/msg/Image"
_STRING_TYPE = "std_msgs/msg/String"


@dataclass(frozen=True)
class SynthBagReport:
    """What `write_synth_bag` wrote.

    Attributes:
        keyframe_stamps_ns: stamps of the keyframes a reader selects (odometry paired to each image).
        keyframe_gt: their ground-truth body poses (the ground truth paired to each image).
        loop_pairs: ground-truth loop pairs ``i < j`` among the keyframes.
        loop_pairs_outside_window: of those, the pairs with ``j - i >= RECENT_WINDOW``.
    """

    path: Path
    format: str
    frames: int
    duration_s: float
    message_counts: dict[str, int]
    keyframe_stamps_ns: npt.NDArray[np.int64]
    keyframe_gt: npt.NDArray[np.float64]
    loop_pairs: int
    loop_pairs_outside_window: int
    elapsed_s: float

    @property
    def keyframes(self) -> int:
        """Return the number of keyframes."""
        return len(self.keyframe_stamps_ns)

    @property
    def frames_per_s(self) -> float:
        """Return the end-to-end generation speed (rendering and writing)."""
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else float("inf")


def _interpolate(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64], f: float) -> npt.NDArray[np.float64]:
    """Return the pose a fraction ``f`` of the way from ``a`` to ``b`` (lerp + quaternion slerp)."""
    out = np.eye(4)
    out[:3, 3] = (1.0 - f) * a[:3, 3] + f * b[:3, 3]
    qa = matrix_to_quaternion(a[:3, :3])
    qb = matrix_to_quaternion(b[:3, :3])
    dot = float(np.dot(qa, qb))
    if dot < 0.0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + f * (qb - qa)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1.0 - f) * theta) * qa + np.sin(f * theta) * qb) / np.sin(theta)
    out[:3, :3] = quaternion_to_matrix(q)
    return out


class _Messages:
    """Builders of the bag's messages (ROS 2 rosbags dataclasses through msg_adapters)."""

    def __init__(self, writer: BagWriter, config: DatasetConfig) -> None:
        from msg_adapters import TypestoreFactory

        self.factory = TypestoreFactory(writer.typestore)
        self.config = config

    def image(self, stamp_ns: int, frame_id: str, rgb: npt.NDArray[np.uint8]) -> Any:
        from msg_adapters import array_to_image_msg

        image: np.ndarray = rgb
        if self.config.encoding in ("mono8", "mono16"):
            import cv2

            image = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
            if self.config.encoding == "mono16":
                image = image.astype(np.uint16) * 257
        return array_to_image_msg(
            image, stamp_ns=stamp_ns, frame_id=frame_id, encoding=self.config.encoding, factory=self.factory
        )

    def camera_info(self, stamp_ns: int, frame_id: str, intr: CameraIntrinsics) -> Any:
        from msg_adapters import intrinsics_to_camera_info

        return intrinsics_to_camera_info(intr, stamp_ns, frame_id, self.factory)

    def odometry(
        self,
        stamp_ns: int,
        frame_id: str,
        pose: npt.NDArray[np.float64],
        twist: npt.NDArray[np.float64],
        covariance: npt.NDArray[np.float64],
    ) -> Any:
        from msg_adapters import stamped_pose_to_odometry

        stamped = StampedPose(stamp_ns=stamp_ns, pose=pose, covariance=covariance)
        return stamped_pose_to_odometry(
            stamped,
            frame_id=frame_id,
            child_frame_id=self.config.frame_ids.body,
            twist=twist,
            factory=self.factory,
        )


class _SynthBag:
    """Stateful writing of frames: pose samples between frame k and k+1 need frame k+1."""

    def __init__(self, writer: BagWriter, config: DatasetConfig) -> None:
        self.writer = writer
        self.config = config
        self.msgs = _Messages(writer, config)
        self.camera_frame = config.camera_frame
        self.topics = config.topics
        for topic, msgtype in (
            (self.topics.image, _IMAGE_TYPE),
            (self.topics.camera_info, CAMERA_INFO_TYPE),
            (self.topics.odometry, ODOMETRY_TYPE),
            (self.topics.ground_truth, ODOMETRY_TYPE),
        ):
            writer.add_topic(topic, msgtype)
        self.paired_odom: list[npt.NDArray[np.float64]] = []
        self.paired_gt: list[npt.NDArray[np.float64]] = []
        self.stamps: list[int] = []

    def _poses(
        self, stamp_ns: int, frame: SynthFrame, nxt: SynthFrame | None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Write odometry and ground truth at ``stamp_ns`` (between ``frame`` and ``nxt``)."""
        if nxt is None:
            odom, gt, twist = frame.odom_pose, frame.gt_pose, frame.odom_twist
        else:
            f = (stamp_ns - frame.stamp_ns) / (nxt.stamp_ns - frame.stamp_ns)
            odom = _interpolate(frame.odom_pose, nxt.odom_pose, f)
            gt = _interpolate(frame.gt_pose, nxt.gt_pose, f)
            twist = (1.0 - f) * frame.odom_twist + f * nxt.odom_twist
        return (
            np.asarray(odom, dtype=np.float64),
            np.asarray(gt, dtype=np.float64),
            np.asarray(twist, dtype=np.float64),
        )

    def write_frame(self, frame: SynthFrame, nxt: SynthFrame | None) -> None:
        """Write one camera frame and the pose samples up to the next frame."""
        stamp = int(frame.stamp_ns)
        self.writer.write(self.topics.image, stamp, self.msgs.image(stamp, self.camera_frame, frame.image))
        self.writer.write(
            self.topics.camera_info,
            stamp,
            self.msgs.camera_info(stamp, self.camera_frame, self.config.intrinsics),
        )
        offsets = [0]
        if nxt is not None:
            offsets.append((int(nxt.stamp_ns) - stamp) // 2)
        frames = self.config.frame_ids
        for n, base in enumerate(offsets):
            samples = []
            for topic, offset in (
                (self.topics.ground_truth, GT_OFFSET_NS),
                (self.topics.odometry, ODOM_OFFSET_NS),
            ):
                at = stamp + base + offset
                if nxt is not None and at >= nxt.stamp_ns:
                    raise ValueError("frames are closer than the pose offsets: frame rate too high")
                odom, gt, twist = self._poses(at, frame, nxt)
                samples.append((topic, at, odom, gt, twist))
            for topic, at, odom, gt, twist in sorted(samples, key=lambda s: s[1]):
                if topic == self.topics.odometry:
                    msg = self.msgs.odometry(at, frames.odometry, odom, twist, _ODOM_COV)
                    if n == 0:
                        self.paired_odom.append(odom)
                else:
                    msg = self.msgs.odometry(at, frames.ground_truth, gt, twist, _GT_COV)
                    if n == 0:
                        self.paired_gt.append(gt)
                self.writer.write(topic, at, msg)
        self.stamps.append(stamp)


def synth_info(sequence: SynthSequence) -> dict[str, str | int | None]:
    """Return the generator settings that reproduce ``sequence`` (recorded in its bag).

    A sequence that is not a generator's (e.g. frames rendered elsewhere) records None where it has no value.
    """
    return {
        "generator": "loopgnn synth",
        "name": sequence.name,
        "dataset": sequence.dataset.name,
        "split": getattr(sequence, "split", None),
        "seed": getattr(sequence, "seed", None),
        "frames": sequence.n_frames,
        "trajectory": getattr(sequence, "trajectory", None),
        "aliasing": getattr(sequence, "aliasing", None),
    }


def read_synth_info(path: Path) -> dict[str, Any] | None:
    """Return the generator settings recorded in a synthetic bag, or None for a bag without them."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)]) as reader:
        connections = [c for c in reader.connections if c.topic == SYNTH_INFO_TOPIC]
        for connection, _, raw in reader.messages(connections=connections):
            msg: Any = reader.deserialize(raw, connection.msgtype)
            data: dict[str, Any] = json.loads(msg.data)
            return data
    return None


def write_synth_bag(
    sequence: SynthSequence,
    out_path: Path,
    *,
    progress: bool = True,
    fmt: str | None = None,
    keyframe_distance_m: float | None = None,
) -> SynthBagReport:
    """Render ``sequence`` and write it as a bag of its dataset's layout.

    Args:
        sequence: the synthetic sequence (rendered lazily while writing).
        out_path: bag path; ``.bag`` means ROS 1, ``.mcap`` a ROS 2 mcap bag (folder without the suffix),
            otherwise a ROS 2 bag folder or, for ROS 1 datasets, ``out_path + ".bag"``.
        progress: show a progress bar.
        fmt: ``ros1``, ``ros2-sqlite3`` or ``ros2-mcap``; the dataset's own format when None.
        keyframe_distance_m: spacing used for the report's keyframe count (the dataset's when None).

    Returns:
        The report: where it wrote, counts, keyframes and ground-truth loop pairs, speed.
    """
    from tqdm import tqdm

    config = sequence.dataset
    bag_fmt, path = bag_format_for(Path(out_path), fmt, config)
    started = time.perf_counter()
    info = json.dumps(synth_info(sequence), sort_keys=True)
    with BagWriter(path, bag_fmt) as writer:
        bag = _SynthBag(writer, config)
        writer.add_topic(SYNTH_INFO_TOPIC, _STRING_TYPE)
        if not writer.is_ros1:
            writer.set_custom_data(SYNTH_INFO_KEY, info)
        previous: SynthFrame | None = None
        frames = tqdm(
            sequence.frames(),
            total=sequence.n_frames,
            desc=f"synth {sequence.name}",
            unit="frame",
            disable=not progress,
        )
        for frame in frames:
            if previous is None:  # the settings, once, at the first frame
                string = writer.typestore.types[_STRING_TYPE]
                writer.write(SYNTH_INFO_TOPIC, int(frame.stamp_ns), string(data=info))
            if previous is not None:
                if frame.stamp_ns <= previous.stamp_ns:
                    raise ValueError("generator stamps must increase")
                bag.write_frame(previous, frame)
            previous = frame
        if previous is not None:
            bag.write_frame(previous, None)
        counts = dict(writer.counts)
    elapsed = time.perf_counter() - started
    stamps = np.asarray(bag.stamps, dtype=np.int64)
    distance = config.keyframe_distance_m if keyframe_distance_m is None else keyframe_distance_m
    kf = select_keyframes(stamps, bag.paired_odom, distance) if len(stamps) else np.zeros(0, dtype=np.int64)
    kf_gt = np.asarray(bag.paired_gt, dtype=np.float64).reshape(-1, 4, 4)[kf]
    labels = loop_label_matrix(kf_gt) if len(kf) else np.zeros((0, 0), dtype=bool)
    report = SynthBagReport(
        path=path,
        format=bag_fmt,
        frames=len(stamps),
        duration_s=float(stamps[-1] - stamps[0]) / 1e9 if len(stamps) > 1 else 0.0,
        message_counts=counts,
        keyframe_stamps_ns=stamps[kf],
        keyframe_gt=kf_gt,
        loop_pairs=len(loop_pairs(labels)),
        loop_pairs_outside_window=len(loop_pairs(labels, min_separation=RECENT_WINDOW)),
        elapsed_s=elapsed,
    )
    _LOG.info(
        "wrote %s bag %s: %d frames in %.1f s (%.1f frames/s)",
        bag_fmt,
        path,
        report.frames,
        elapsed,
        report.frames_per_s,
    )
    return report
