"""ROS 1 and ROS 2 bags through rosbags: keyframes out of recorded bags, and a small bag writer.

Reading: `BagKeyframeReader` opens a ``.bag``, a ROS 2 bag folder or its ``.mcap``/``.db3`` read-only
with `rosbags.highlevel.AnyReader`, finds the dataset's topics (from a config or detected), pairs
every camera image with the nearest odometry and ground-truth messages within the dataset's
tolerance (`loopgnn_ros.core.sync.ApproximateTimePairer`), selects keyframes every
``keyframe_distance_m`` of odometry path (or ground-truth path, as the dataset config's ``keyframe_poses``
says), and prepares only the keyframe images. An image whose header stamp is zero (nclt2ros writes
them so) is stamped with its bag time.
Message conversion is `msg_adapters`' job. Writing is `loopgnn_ros.data.writer.BagWriter`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.image import prepare_image, prepared_intrinsics
from loopgnn_ros.core.keyframes import KeyframeSelector
from loopgnn_ros.core.sync import ApproximateTimePairer, PairerStats
from loopgnn_ros.core.types import CameraIntrinsics, Keyframe, StampedPose
from loopgnn_ros.data.datasets import DATASET_NAMES, DatasetConfig, load_dataset_config
from loopgnn_ros.data.sequence import KeyframeRecord, KeyframeSequence

__all__ = [
    "BAG_FORMATS",
    "IMAGE_TYPES",
    "ODOMETRY_TYPE",
    "BagError",
    "BagKeyframeReader",
    "BagTopics",
    "PairedFrame",
    "bag_topics",
    "detect_dataset",
    "load_bag_sequence",
    "resolve_topics",
]

_LOG = logging.getLogger(__name__)

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
#: writer formats: ROS 1 bag, ROS 2 bag with the sqlite3 or mcap storage plugin
BAG_FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")
#: pivots waiting for odometry / ground truth are decided after this much newer data (bounds memory)
_MAX_WAIT_NS = 2_000_000_000
_QUEUE = 256


class BagError(ValueError):
    """A bag cannot be used: missing topics, wrong message types, unreadable file."""


@contextmanager
def _open(path: Path) -> Iterator[Any]:
    """Open a bag with rosbags; an unreadable or damaged bag is a :class:`BagError` naming the file."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    if not Path(path).exists():
        raise FileNotFoundError(f"bag {path} does not exist")
    try:
        reader = AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:
        raise BagError(f"cannot open bag {path}: {exc} (truncated or not a bag?)") from exc
    try:
        yield reader
    except AnyReaderError as exc:
        raise BagError(f"cannot read bag {path}: {exc} (truncated?)") from exc
    finally:
        reader.close()


def bag_topics(path: Path) -> dict[str, str]:
    """Return ``{topic: message type}`` of a bag."""
    with _open(path) as reader:
        return {topic: str(info.msgtype) for topic, info in reader.topics.items()}


def _image_topic(config: DatasetConfig, topics: Mapping[str, str]) -> str | None:
    for name in (config.topics.image, f"{config.topics.image}/compressed"):
        if topics.get(name) in IMAGE_TYPES:
            return name
    return None


def detect_dataset(topics: Mapping[str, str]) -> DatasetConfig:
    """Return the dataset config whose image topic (and most pose topics) the bag has.

    Raises:
        BagError: if no known dataset matches.
    """
    best: tuple[int, DatasetConfig] | None = None
    for name in DATASET_NAMES:
        config = load_dataset_config(name)
        if _image_topic(config, topics) is None:
            continue
        score = sum(
            topics.get(t) == ODOMETRY_TYPE for t in (config.topics.odometry, config.topics.ground_truth)
        )
        if best is None or score > best[0]:
            best = (score, config)
    if best is None:
        raise BagError(
            f"cannot tell the dataset of this bag: none of {list(DATASET_NAMES)} has its image topic among "
            f"{sorted(topics)}; pass dataset= (a name or a YAML file naming the topics)"
        )
    return best[1]


@dataclass(frozen=True)
class BagTopics:
    """Topics of one bag resolved against a dataset config (None = absent)."""

    image: str
    image_type: str
    camera_info: str | None
    odometry: str | None
    ground_truth: str | None


def resolve_topics(config: DatasetConfig, topics: Mapping[str, str], *, where: str = "bag") -> BagTopics:
    """Find the dataset's topics in a bag's topic list and check their types.

    Raises:
        BagError: if the image topic is missing, both pose topics are missing, or a type is wrong.
    """
    listing = ", ".join(f"{t} [{m}]" for t, m in sorted(topics.items())) or "none"
    image = _image_topic(config, topics)
    if image is None:
        raise BagError(
            f"{where} has no image topic {config.topics.image!r} (sensor_msgs/Image or CompressedImage) of "
            f"dataset {config.name!r}; its topics: {listing}. "
            "Pass the right dataset or a YAML naming the topics"
        )

    def optional(name: str, msgtype: str) -> str | None:
        if name not in topics:
            return None
        if topics[name] != msgtype:
            raise BagError(f"{where}: topic {name} is {topics[name]}, expected {msgtype}")
        return name

    odometry = optional(config.topics.odometry, ODOMETRY_TYPE)
    ground_truth = optional(config.topics.ground_truth, ODOMETRY_TYPE)
    if odometry is None and ground_truth is None:
        raise BagError(
            f"{where} has neither the odometry topic {config.topics.odometry!r} nor the ground-truth topic "
            f"{config.topics.ground_truth!r} (nav_msgs/Odometry) of dataset {config.name!r}; "
            f"its topics: {listing}"
        )
    if odometry is None:
        _LOG.warning(
            "%s has no odometry topic %s: using ground truth as keyframe poses", where, config.topics.odometry
        )
    return BagTopics(
        image=image,
        image_type=topics[image],
        camera_info=optional(config.topics.camera_info, CAMERA_INFO_TYPE),
        odometry=odometry,
        ground_truth=ground_truth,
    )


def _camera_info_intrinsics(msg: Any) -> CameraIntrinsics | None:
    """Return the rectified intrinsics of a CameraInfo (P, else K), None if uncalibrated."""
    from msg_adapters import MessageConversionError, camera_info_to_intrinsics

    for use_projection in (True, False):
        try:
            return camera_info_to_intrinsics(msg, use_projection=use_projection)
        except MessageConversionError:
            continue
    return None


@dataclass(frozen=True)
class PairedFrame:
    """A camera message and the odometry / ground truth nearest to it."""

    stamp_ns: int
    image_msg: Any
    odometry: StampedPose | None
    ground_truth: StampedPose | None


@dataclass
class ReadStats:
    """What a pass over a bag saw."""

    images: int = 0
    odometry: int = 0
    ground_truth: int = 0
    keyframes: int = 0
    invalid_poses: int = 0
    zero_stamps: int = 0
    pairing: PairerStats = field(default_factory=PairerStats)


class BagKeyframeReader:
    """Keyframes of one bag (see the module docstring).

    Args:
        path: ``.bag`` file, ROS 2 bag folder, or ``.mcap``/``.db3`` file.
        dataset: dataset config name or YAML path; detected from the topics if None.
        keyframe_distance_m: keyframe spacing; the dataset's when None.
        tolerance_ns: image / pose pairing tolerance; the dataset's when None.

    Raises:
        BagError: if the bag lacks the dataset's topics.
    """

    def __init__(
        self,
        path: Path,
        *,
        dataset: str | None = None,
        keyframe_distance_m: float | None = None,
        tolerance_ns: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.bag_topics = bag_topics(self.path)
        self.config = load_dataset_config(dataset) if dataset else detect_dataset(self.bag_topics)
        self.topics = resolve_topics(self.config, self.bag_topics, where=f"bag {self.path}")
        self.keyframe_distance_m = (
            self.config.keyframe_distance_m if keyframe_distance_m is None else float(keyframe_distance_m)
        )
        self.tolerance_ns = self.config.pairing_tolerance_ns if tolerance_ns is None else int(tolerance_ns)
        self.raw_intrinsics = self._read_intrinsics()
        self.stats = ReadStats()

    @property
    def name(self) -> str:
        """Return the sequence name: the bag's file or folder name without suffix."""
        return self.path.stem if self.path.is_file() else self.path.name

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Return the intrinsics of the prepared images."""
        return prepared_intrinsics(self.raw_intrinsics, self.config.prepare_width, self.config.prepare_height)

    def _read_intrinsics(self) -> CameraIntrinsics:
        """Return the first camera_info's intrinsics, else the config's."""
        if self.topics.camera_info is None:
            _LOG.info(
                "bag %s has no camera_info: using the intrinsics of dataset %s", self.path, self.config.name
            )
            return self.config.intrinsics
        with _open(self.path) as reader:
            conns = [c for c in reader.connections if c.topic == self.topics.camera_info]
            for conn, _, raw in reader.messages(connections=conns):
                found = _camera_info_intrinsics(reader.deserialize(raw, conn.msgtype))
                break
            else:
                found = None
        if found is None:
            return self.config.intrinsics
        cfg = self.config.intrinsics.scaled(found.width, found.height)
        if not np.allclose(
            [found.fx, found.fy, found.cx, found.cy], [cfg.fx, cfg.fy, cfg.cx, cfg.cy], rtol=0.01
        ):
            _LOG.warning(
                "bag %s camera_info %s differs from dataset %s: using the bag's", self.path, found, cfg
            )
        return found

    def template(self) -> KeyframeSequence:
        """Return an empty sequence carrying this bag's name, camera and dataset."""
        return KeyframeSequence(
            name=self.name,
            intrinsics=self.intrinsics,
            body_t_camera=self.config.body_t_camera.copy(),
            keyframes=[],
            gt_poses=None,
            loop_gt=None,
            dataset=self.config.name,
            source=str(self.path),
        )

    def frames(self, *, progress: bool = False) -> Iterator[PairedFrame]:
        """Yield every camera message paired with its nearest odometry / ground truth, in time order."""
        from tqdm import tqdm

        from msg_adapters import header_stamp_ns, odometry_to_stamped_pose

        streams = {
            "image": self.topics.image,
            "odometry": self.topics.odometry,
            "gt": self.topics.ground_truth,
        }
        by_topic = {topic: name for name, topic in streams.items() if topic is not None}
        pairer: ApproximateTimePairer[Any] = ApproximateTimePairer(
            list(by_topic.values()), slop_ns=self.tolerance_ns, queue_size=_QUEUE, max_age_ns=_MAX_WAIT_NS
        )
        self.stats = ReadStats(pairing=pairer.stats)
        with _open(self.path) as reader:
            conns = [c for c in reader.connections if c.topic in by_topic]
            total = sum(c.msgcount for c in conns)
            bar = tqdm(
                total=total, desc=f"reading {self.name}", unit="msg", disable=not progress, leave=False
            )
            try:
                for conn, bag_ns, raw in reader.messages(connections=conns):
                    bar.update(1)
                    stream = by_topic[conn.topic]
                    msg = reader.deserialize(raw, conn.msgtype)
                    if stream == "image":
                        self.stats.images += 1
                        item: Any = msg
                        stamp = header_stamp_ns(msg) or self._bag_stamp(int(bag_ns))
                    else:
                        if stream == "odometry":
                            self.stats.odometry += 1
                        else:
                            self.stats.ground_truth += 1
                        try:
                            item = odometry_to_stamped_pose(msg)
                        except ValueError as exc:
                            self.stats.invalid_poses += 1
                            _LOG.debug("skipping %s message: %s", conn.topic, exc)
                            continue
                        stamp = item.stamp_ns
                    yield from (self._paired(m) for m in pairer.push(stream, stamp, item))
                yield from (self._paired(m) for m in pairer.flush())
            finally:
                bar.close()

    def _bag_stamp(self, bag_ns: int) -> int:
        if not self.stats.zero_stamps:
            _LOG.info("bag %s: images with a zero header stamp take their bag time", self.path)
        self.stats.zero_stamps += 1
        return bag_ns

    def _paired(self, match: Any) -> PairedFrame:
        return PairedFrame(
            stamp_ns=match.stamp_ns,
            image_msg=match.items["image"],
            odometry=match.items.get("odometry"),
            ground_truth=match.items.get("gt"),
        )

    def _prepare(self, msg: Any) -> npt.NDArray[np.uint8]:
        from msg_adapters import compressed_msg_to_array, image_msg_to_array

        compressed = self.topics.image_type == IMAGE_TYPES[1]
        raw = compressed_msg_to_array(msg) if compressed else image_msg_to_array(msg)
        valid: int | None = None
        if self.config.valid_rows < self.config.height:
            valid = round(self.config.valid_rows * raw.shape[0] / self.config.height)
        return prepare_image(raw, self.config.prepare_width, self.config.prepare_height, valid)

    def records(self, *, progress: bool = False) -> Iterator[KeyframeRecord]:
        """Yield the keyframes (with prepared images) in time order."""
        selector = KeyframeSelector(self.keyframe_distance_m)
        on_gt = self.config.keyframe_poses == "ground_truth" and self.topics.ground_truth is not None
        for frame in self.frames(progress=progress):
            pose_source = frame.odometry if frame.odometry is not None else frame.ground_truth
            spacing = frame.ground_truth if on_gt else pose_source
            if pose_source is None or spacing is None:
                continue
            try:
                is_keyframe = selector.offer(frame.stamp_ns, spacing.pose)
            except ValueError as exc:
                self.stats.invalid_poses += 1
                _LOG.debug("skipping frame at %d: %s", frame.stamp_ns, exc)
                continue
            if not is_keyframe:
                continue
            keyframe = Keyframe(
                id=self.stats.keyframes,
                stamp_ns=frame.stamp_ns,
                pose=pose_source.pose,
                covariance=pose_source.covariance,
            )
            self.stats.keyframes += 1
            gt = None if frame.ground_truth is None else frame.ground_truth.pose
            yield KeyframeRecord(keyframe=keyframe, image=self._prepare(frame.image_msg), gt_pose=gt)
        self._log_summary()

    def _log_summary(self) -> None:
        pairing = self.stats.pairing
        _LOG.info(
            "bag %s (%s): %d images, %d paired, %d unpaired, %d keyframes every %.2f m",
            self.path,
            self.config.name,
            self.stats.images,
            pairing.matched,
            pairing.unmatched,
            self.stats.keyframes,
            self.keyframe_distance_m,
        )
        if self.stats.invalid_poses:
            _LOG.warning("bag %s: %d frames skipped for invalid poses", self.path, self.stats.invalid_poses)


def load_bag_sequence(
    path: Path,
    *,
    dataset: str | None = None,
    keyframe_distance_m: float | None = None,
    progress: bool = False,
) -> KeyframeSequence:
    """Read the keyframes of a bag into memory (big bags: `sources.load_sequence` with ``cache_dir``)."""
    reader = BagKeyframeReader(path, dataset=dataset, keyframe_distance_m=keyframe_distance_m)
    records = list(reader.records(progress=progress))
    has_gt = bool(records) and all(r.gt_pose is not None for r in records)
    template = reader.template()
    return KeyframeSequence.from_images(
        name=template.name,
        intrinsics=template.intrinsics,
        body_t_camera=template.body_t_camera,
        keyframes=[r.keyframe for r in records],
        images=[r.image for r in records],
        gt_poses=np.stack([np.asarray(r.gt_pose) for r in records]) if has_gt else None,
        dataset=template.dataset,
        source=template.source,
    )
