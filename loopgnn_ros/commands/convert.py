"""``loopgnn convert nclt``: write a raw NCLT session as a bag that `replay`, the detector and evaluate read.

Example::

    loopgnn convert nclt ~/nclt --date 2012-01-22 --camera 5 --scale 0.5 --out nclt_2012-01-22

The bag has the topics of nclt2ros (``config/datasets/nclt.yaml``): ``/images/raw<N>``
(sensor_msgs/Image bgr8, upright, frame ``camera``, undistorted when cam_params has the U2D map, header
stamps set), ``/images/raw<N>/camera_info``, ``/odom`` (wheel odometry, ``odom_link`` -> ``base_link``),
``/ground_truth`` (frame ``ground_truth_link``) and ``/tf_static`` (``base_link`` -> ``camera``). Poses are
in the FLU convention of `loopgnn_ros.data.nclt_raw`, ground truth and odometry alike.
"""

from __future__ import annotations

import argparse
import heapq
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from loopgnn_ros.commands.sources import add_nclt_arguments
from loopgnn_ros.data.bags import BAG_FORMATS, CAMERA_INFO_TYPE, ODOMETRY_TYPE

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from loopgnn_ros.data.nclt_raw import NcltSession
    from loopgnn_ros.data.writer import BagWriter

__all__ = ["CAMERA_FRAME", "GT_FRAME", "ODOM_FRAME", "add_arguments", "convert_nclt", "run"]

_LOG = logging.getLogger(__name__)
#: frame ids of nclt2ros (nclt2ros/converter/base_convert.py)
CAMERA_FRAME = "camera"
ODOM_FRAME = "odom_link"
GT_FRAME = "ground_truth_link"
BODY_FRAME = "base_link"
_FORMATS = ("ros2-sqlite3", "ros2-mcap", "ros1")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command line of ``loopgnn convert``."""
    parser.add_argument("kind", choices=("nclt",), help="what to convert: nclt = a raw NCLT session")
    parser.add_argument("session", type=Path, help="raw NCLT session folder (images/, ground_truth/, ...)")
    add_nclt_arguments(parser)
    parser.add_argument(
        "--out", type=Path, required=True, help="bag to write (.bag, .mcap, .db3 or a folder)"
    )
    parser.add_argument(
        "--format", choices=_FORMATS, default=None, help="bag format (default: from --out, else ros2-sqlite3)"
    )
    parser.add_argument(
        "--scale", type=float, default=1.0, help="downscale factor of the images, e.g. 0.5 (default 1)"
    )
    parser.add_argument("--no-undistort", action="store_true", help="keep the images distorted")
    parser.add_argument("--dataset", default=None, help="dataset config (default nclt)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Convert the session; return the exit code."""
    from loopgnn_ros.data.datasets import load_dataset_config
    from loopgnn_ros.data.nclt_raw import NcltSession
    from loopgnn_ros.data.writer import bag_format_for

    if not 0.0 < args.scale <= 1.0:
        raise ValueError(f"--scale must be in (0, 1], got {args.scale}")
    session = NcltSession(
        args.session,
        camera=args.camera,
        date=args.date,
        dataset=args.dataset,
        undistort=not args.no_undistort,
    )
    requested = args.format
    if requested is None and args.out.suffix.lower() not in (".bag", ".mcap", ".db3"):
        requested = "ros2-sqlite3"
    fmt, path = bag_format_for(args.out, requested, load_dataset_config(session.config.name))
    counts = convert_nclt(session, path, fmt, scale=args.scale, progress=not args.no_progress)
    _LOG.info(
        "wrote %s bag %s: %s", fmt, path, ", ".join(f"{topic}={count}" for topic, count in counts.items())
    )
    return 0


def _events(session: NcltSession) -> Iterator[tuple[int, int, str, int]]:
    """Yield ``(stamp_ns, order, stream, index)`` of every image and pose row, in time order."""
    streams: list[Iterator[tuple[int, int, str, int]]] = [
        ((int(p.stem) * 1000, 0, "image", i) for i, p in enumerate(session.image_paths))
    ]
    for order, (name, table) in enumerate((("odom", session.odometry), ("gt", session.ground_truth)), 1):
        if table is not None:
            streams.append(_rows(table[0], order, name))
    return heapq.merge(*streams)


def _rows(utimes: npt.NDArray[np.int64], order: int, name: str) -> Iterator[tuple[int, int, str, int]]:
    for i, utime in enumerate(utimes):
        yield int(utime) * 1000, order, name, i


def _scaled(image: npt.NDArray[np.uint8], scale: float) -> npt.NDArray[np.uint8]:
    import cv2
    import numpy as np

    if scale >= 1.0:
        return image
    size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
    return np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)


class _Topics:
    """The converted bag's topics and their message builders."""

    def __init__(self, writer: BagWriter, session: NcltSession) -> None:
        from msg_adapters import TypestoreFactory

        self.writer = writer
        self.session = session
        self.factory = TypestoreFactory(writer.typestore)
        topics = session.config.topics
        self.image = f"/images/raw{session.camera}"
        self.camera_info = f"{self.image}/camera_info"
        self.odometry = topics.odometry
        self.ground_truth = topics.ground_truth
        for topic, msgtype in (
            (self.image, "sensor_msgs/msg/Image"),
            (self.camera_info, CAMERA_INFO_TYPE),
            (self.odometry, ODOMETRY_TYPE),
            (self.ground_truth, ODOMETRY_TYPE),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ):
            writer.add_topic(topic, msgtype)

    def write_static(self, stamp_ns: int) -> None:
        import msg_adapters as ma

        transform = ma.matrix_to_transform_stamped(
            self.session.body_t_camera, stamp_ns, BODY_FRAME, CAMERA_FRAME, self.factory
        )
        self.writer.write("/tf_static", stamp_ns, ma.tf_message([transform], self.factory))

    def write_image(self, stamp_ns: int, image: npt.NDArray[np.uint8]) -> None:
        import msg_adapters as ma

        msg = ma.array_to_image_msg(
            image, stamp_ns=stamp_ns, frame_id=CAMERA_FRAME, encoding="bgr8", factory=self.factory
        )
        self.writer.write(self.image, stamp_ns, msg)
        intr = self.session.raw_intrinsics.scaled(image.shape[1], image.shape[0])
        info = ma.intrinsics_to_camera_info(intr, stamp_ns, CAMERA_FRAME, self.factory)
        self.writer.write(self.camera_info, stamp_ns, info)

    def write_pose(self, stream: str, stamp_ns: int, pose: Any) -> None:
        import msg_adapters as ma
        from loopgnn_ros.core.types import StampedPose

        odom = stream == "odom"
        msg = ma.stamped_pose_to_odometry(
            StampedPose(stamp_ns, pose),
            frame_id=ODOM_FRAME if odom else GT_FRAME,
            child_frame_id=BODY_FRAME if odom else "",
            factory=self.factory,
        )
        self.writer.write(self.odometry if odom else self.ground_truth, stamp_ns, msg)


def convert_nclt(
    session: NcltSession, out: Path, fmt: str, *, scale: float = 1.0, progress: bool = True
) -> dict[str, int]:
    """Write a raw NCLT session to a new bag; return the message count of each topic.

    Raises:
        BagError: if ``out`` exists or ``fmt`` is unknown.
    """
    from tqdm import tqdm

    from loopgnn_ros.data.writer import BagWriter

    if fmt not in BAG_FORMATS:
        raise ValueError(f"unknown bag format {fmt!r}: use one of {BAG_FORMATS}")
    bar = tqdm(
        total=len(session.image_paths), desc=f"convert {session.name}", unit="image", disable=not progress
    )
    with BagWriter(out, fmt) as writer:
        topics = _Topics(writer, session)
        first = True
        for stamp_ns, _, stream, index in _events(session):
            if first:
                topics.write_static(stamp_ns)
                first = False
            if stream == "image":
                topics.write_image(stamp_ns, _scaled(session.upright(session.image_paths[index]), scale))
                bar.update(1)
            else:
                table = session.odometry if stream == "odom" else session.ground_truth
                assert table is not None
                topics.write_pose(stream, stamp_ns, table[1][index])
        counts = dict(writer.counts)
    bar.close()
    return counts
