"""Write ROS 1 and ROS 2 bags with rosbags (:mod:`loopgnn_ros.data.bags` reads them)."""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

from loopgnn_ros.data.bags import BAG_FORMATS, BagError
from loopgnn_ros.data.datasets import DatasetConfig

__all__ = ["BagWriter", "bag_format_for"]

#: standard definitions a rosbags typestore may lack (its ROS 1 Noetic store has no tf2_msgs)
_MISSING_DEFINITIONS = {"tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms"}


def bag_format_for(out: Path, requested: str | None, dataset: DatasetConfig) -> tuple[str, Path]:
    """Return the writer format and the bag path to create for an output path.

    ``.bag`` means ROS 1, ``.mcap`` ROS 2 with mcap storage (the bag folder is the path without the
    suffix), ``.db3`` ROS 2 sqlite3; otherwise ``requested`` or the dataset's own format decides.

    Raises:
        BagError: if the requested format contradicts the suffix or is unknown.
    """
    out = Path(out)
    by_suffix = {".bag": "ros1", ".mcap": "ros2-mcap", ".db3": "ros2-sqlite3"}.get(out.suffix.lower())
    if requested is not None and requested not in BAG_FORMATS:
        raise BagError(f"unknown bag format {requested!r}: use one of {BAG_FORMATS}")
    if requested is not None and by_suffix is not None and requested != by_suffix:
        raise BagError(f"--format {requested} contradicts the output suffix {out.suffix!r}")
    fmt = requested or by_suffix or ("ros1" if dataset.bag_format == "ros1" else "ros2-sqlite3")
    if fmt == "ros1":
        return fmt, out if out.suffix.lower() == ".bag" else out.with_name(out.name + ".bag")
    return fmt, out.with_suffix("") if by_suffix is not None else out


class BagWriter:
    """Write messages to a new ROS 1 or ROS 2 bag.

    Messages are built as ROS 2 (Jazzy) rosbags dataclasses, e.g. with
    ``msg_adapters.TypestoreFactory(writer.typestore)``; for ROS 1 they are serialised to CDR and
    converted with ``cdr_to_ros1``, under the ROS 1 (Noetic) definitions and md5 sums.
    Use as a context manager: `add_topic`, then `write`.
    """

    def __init__(self, path: Path, fmt: str) -> None:
        from rosbags.typesys import Stores, get_typestore

        if fmt not in BAG_FORMATS:
            raise BagError(f"unknown bag format {fmt!r}: use one of {BAG_FORMATS}")
        self.path = Path(path)
        self.format = fmt
        self.is_ros1 = fmt == "ros1"
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self._ros1_typestore = get_typestore(Stores.ROS1_NOETIC) if self.is_ros1 else None
        self._writer: Any = None
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        if self.path.exists():
            raise BagError(f"{self.path} exists already: remove it or choose another output path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.is_ros1:
            self._writer = Writer1(self.path)
        else:
            plugin = StoragePlugin.MCAP if self.format == "ros2-mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(self.path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        self._writer.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register a topic of a message type (e.g. ``sensor_msgs/msg/Image``)."""
        if self._writer is None:
            raise BagError("BagWriter is not open: use it in a with-block")
        store = self._ros1_typestore if self._ros1_typestore is not None else self.typestore
        for typestore in {id(s): s for s in (store, self.typestore)}.values():
            if msgtype not in typestore.fielddefs and msgtype in _MISSING_DEFINITIONS:
                from rosbags.typesys import get_types_from_msg

                typestore.register(get_types_from_msg(_MISSING_DEFINITIONS[msgtype], msgtype))
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=store)
        self.counts[topic] = 0

    def set_custom_data(self, key: str, value: str) -> None:
        """Record ``key: value`` in an open ROS 2 bag's ``metadata.yaml`` (raises BagError otherwise)."""
        if self._writer is None or self.is_ros1:
            raise BagError("custom data needs an open ROS 2 bag writer")
        self._writer.set_custom_data(key, value)

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        """Serialise and write one message logged at ``stamp_ns``."""
        conn = self._connections[topic]
        data = self.typestore.serialize_cdr(msg, conn.msgtype)
        if self.is_ros1:
            data = self.typestore.cdr_to_ros1(data, conn.msgtype)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1
