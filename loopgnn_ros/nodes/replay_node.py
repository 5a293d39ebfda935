"""``replay``: publish a dataset bag's camera, odometry and ground-truth topics live, with /clock.

ROS 2 bags are passed through as raw CDR bytes (rclpy's serialized publish); ROS 1 bags are converted
to CDR on the byte level with a ROS 2 typestore's ``ros1_to_cdr``. A camera message whose header stamp is
zero (nclt2ros bags are written so) goes out stamped with its bag time. Messages go out paced by their bag
time divided by ``--rate``, each preceded by a ``/clock`` tick so that nodes can run with
``use_sim_time``. Every publisher is RELIABLE (best effort drops large images).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from loopgnn_ros.core.settings import setting, setting_metadata, setting_of, validate

__all__ = ["ReplayOptions", "build_parser", "detect_dataset", "main", "options_from_args", "replay"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how fast (the ``replay`` command line mirrors these fields)."""

    bag: Path = field(metadata=setting_metadata("ROS 1 .bag, ROS 2 bag folder, or .mcap/.db3 file"))
    dataset: str | None = setting(None, "td2 | nclt | config YAML (default: detect from topics)")
    rate: float = setting(1.0, "playback speed factor (2.0 = twice real time)", low=0.0, low_open=True)
    start_s: float = setting(0.0, "seconds to skip at the start", low=0.0)
    duration_s: float | None = setting(None, "seconds to replay (default: all)", low=0.0)
    wait_subscribers_s: float = setting(10.0, "seconds to wait for an image subscriber", low=0.0)
    progress: bool = setting(True, "show a progress bar")

    def __post_init__(self) -> None:
        validate(self)


_FIELDS = {f.name: f for f in fields(ReplayOptions)}


def _help(name: str) -> str:
    """Return the ``--help`` text of a ReplayOptions field: its description and default."""
    f = _FIELDS[name]
    spec = setting_of(f)
    text = spec.description if spec else name
    if f.default is not MISSING and f.default is not None and "default" not in text:
        text += f" (default {f.default})"
    return text


def _default(name: str) -> Any:
    return _FIELDS[name].default


def build_parser() -> argparse.ArgumentParser:
    """Return the ``replay`` argument parser (help and defaults from :class:`ReplayOptions`)."""
    parser = argparse.ArgumentParser(prog="replay", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("bag", type=Path, help=_help("bag"))
    parser.add_argument("--dataset", default=_default("dataset"), help=_help("dataset"))
    parser.add_argument("--rate", type=float, default=_default("rate"), help=_help("rate"))
    parser.add_argument("--start", type=float, default=_default("start_s"), help=_help("start_s"))
    parser.add_argument("--duration", type=float, default=_default("duration_s"), help=_help("duration_s"))
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=_default("wait_subscribers_s"),
        help=_help("wait_subscribers_s"),
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    from loopgnn_ros.console import package_version

    parser.add_argument("--version", action="version", version=f"replay (loopgnn_ros) {package_version()}")
    return parser


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    """Return the options of parsed ``replay`` arguments.

    Raises:
        ValueError: ``<field>=<value> is out of range ...`` for a bad value.
    """
    return ReplayOptions(
        bag=args.bag,
        dataset=args.dataset,
        rate=args.rate,
        start_s=args.start,
        duration_s=args.duration,
        wait_subscribers_s=args.wait_subscribers,
        progress=not args.no_progress,
    )


def _bag_paths(bag: Path) -> list[Path]:
    if not bag.exists():
        raise FileNotFoundError(f"no bag at {bag}")
    if bag.is_file() and bag.suffix in (".mcap", ".db3") and (bag.parent / "metadata.yaml").is_file():
        return [bag.parent]
    return [bag]


def detect_dataset(topics: Sequence[str]) -> str:
    """Return the name of the dataset whose image topic is among ``topics``.

    Raises:
        ValueError: if no known dataset's image topic is in the bag.
    """
    from loopgnn_ros.data.datasets import DATASET_NAMES, load_dataset_config

    for name in DATASET_NAMES:
        if load_dataset_config(name).topics.image in topics:
            return name
    raise ValueError(f"cannot tell the dataset from the bag topics {sorted(topics)}: pass --dataset")


def _message_class(msgtype: str) -> Any:
    package, _, name = msgtype.partition("/msg/")
    if not name:
        raise ValueError(f"cannot publish {msgtype!r}: not a package/msg/Name message type")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {msgtype} is not installed for rclpy: {exc}") from exc


@dataclass(frozen=True)
class _Stream:
    topic: str
    msgtype: str
    publisher: Any


def _read(
    reader: Any, connections: list[Any], start_ns: int, end_ns: int | None
) -> Iterator[tuple[Any, int, Any]]:
    for conn, stamp, raw in reader.messages(connections=connections, start=start_ns, stop=end_ns):
        yield conn, int(stamp), raw


def replay(node: Any, options: ReplayOptions) -> int:
    """Publish the bag through ``node``'s publishers; return the number of messages published.

    Raises:
        FileNotFoundError: if the bag does not exist.
        ValueError: if the dataset cannot be told, or the bag has none of its topics.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from rosgraph_msgs.msg import Clock
    from tqdm import tqdm

    from loopgnn_ros.data.datasets import load_dataset_config
    from msg_adapters import restamp_cdr_header

    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )
    ros2_store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader(_bag_paths(options.bag), default_typestore=ros2_store) as reader:
        bag_topics = {c.topic for c in reader.connections}
        dataset = load_dataset_config(options.dataset or detect_dataset(sorted(bag_topics)))
        wanted = [
            dataset.topics.image,
            dataset.topics.camera_info,
            dataset.topics.odometry,
            dataset.topics.ground_truth,
        ]
        compressed = [f"{dataset.topics.image}/compressed"]
        connections = [c for c in reader.connections if c.topic in (*wanted, *compressed)]
        if not connections:
            raise ValueError(f"{options.bag} has none of the {dataset.name} topics {wanted}")
        streams: dict[str, _Stream] = {}
        for conn in connections:
            if conn.topic not in streams:
                cls = _message_class(conn.msgtype)
                streams[conn.topic] = _Stream(
                    conn.topic, conn.msgtype, node.create_publisher(cls, conn.topic, qos)
                )
        clock_pub = node.create_publisher(Clock, "/clock", 10)
        image_topics = [t for t in (dataset.topics.image, *compressed) if t in streams]
        _wait_for_subscribers(node, [streams[t].publisher for t in image_topics], options.wait_subscribers_s)
        _report_subscribers(node, streams, image_topics, dataset.name)

        start_ns = int(reader.start_time + options.start_s * 1e9)
        end_ns = None if options.duration_s is None else int(start_ns + options.duration_s * 1e9)
        total_s = ((end_ns or reader.end_time) - start_ns) / 1e9
        convert = not reader.is2
        if convert:
            for conn in connections:
                if conn.msgtype not in ros2_store.fielddefs:
                    raise ValueError(f"cannot convert ROS 1 type {conn.msgtype}: not a ROS 2 Jazzy type")
        wall0 = time.monotonic()
        published = 0
        bar = tqdm(total=max(total_s, 0.0), unit="s", disable=not options.progress, desc="replay")
        shown = 0.0
        for conn, stamp, raw in _read(reader, connections, start_ns, end_ns):
            bag_s = (stamp - start_ns) / 1e9
            delay = wall0 + bag_s / options.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            data = bytes(ros2_store.ros1_to_cdr(raw, conn.msgtype)) if convert else bytes(raw)
            if conn.topic in image_topics:
                data = restamp_cdr_header(data, stamp)
            clock = Clock()
            clock.clock.sec, clock.clock.nanosec = divmod(stamp, 1_000_000_000)
            clock_pub.publish(clock)
            streams[conn.topic].publisher.publish(data)
            published += 1
            bar.update(bag_s - shown)
            shown = bag_s
        bar.close()
    time.sleep(0.5)  # let RELIABLE writers hand their last samples over before the node goes away
    _LOG.info("replayed %d messages of %s in %.1f s", published, options.bag, time.monotonic() - wall0)
    return published


def _wait_for_subscribers(node: Any, publishers: list[Any], timeout_s: float) -> None:
    deadline = time.monotonic() + max(timeout_s, 0.0)
    while time.monotonic() < deadline:
        if publishers and all(p.get_subscription_count() > 0 for p in publishers):
            time.sleep(0.3)  # discovery is symmetric only after a moment
            return
        time.sleep(0.05)
    if timeout_s > 0:
        _LOG.warning("no subscriber on the image topic after %.1f s: replaying anyway", timeout_s)


def _waiting_topics(node: Any, published: Sequence[str]) -> dict[str, list[str]]:
    """Return ``{node name: topics}`` of the graph's other nodes' subscriptions this replay does not feed."""
    ignored = {"/clock", "/parameter_events", "/rosout", *published}
    out: dict[str, list[str]] = {}
    for name, namespace in node.get_node_names_and_namespaces():
        if name == node.get_name() and namespace == node.get_namespace():
            continue
        try:
            subscribed = node.get_subscriber_names_and_types_by_node(name, namespace)
        except Exception:  # the node left the graph meanwhile
            continue
        topics = sorted(topic for topic, _ in subscribed if topic not in ignored and "/_" not in topic)
        if topics:
            out[f"{namespace.rstrip('/')}/{name}"] = topics
    return out


def _report_subscribers(
    node: Any, streams: dict[str, _Stream], image_topics: list[str], dataset: str
) -> None:
    """Log the replayed topics nobody subscribes to and the topics the graph's nodes wait on instead."""
    unheard = [t for t, s in streams.items() if s.publisher.get_subscription_count() == 0]
    if not unheard:
        return
    if not any(t in unheard for t in image_topics):
        _LOG.info("nobody subscribes to %s (replayed anyway)", ", ".join(unheard))
        return
    waiting = _waiting_topics(node, list(streams))
    hint = "; ".join(f"{name} subscribes to {', '.join(topics)}" for name, topics in waiting.items())
    _LOG.warning(
        "nobody subscribes to %s; %s: start the detector with `--ros-args --params-file config/%s.yaml`",
        ", ".join(unheard),
        hint or "no node subscribes to anything this bag holds",
        dataset,
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Run the ``replay`` console script (an error is one line naming the bag; ``--debug`` adds the trace)."""
    from rclpy.utilities import remove_ros_args

    from loopgnn_ros.console import setup_console

    args_all = list(sys.argv if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(remove_ros_args(args_all)[1:])
    setup_console()
    try:
        options = options_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))  # exits with status 2
    sys.exit(_run(options, args_all, args.debug))


def _run(options: ReplayOptions, args_all: list[str], debug: bool) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args_all)
    node = rclpy.create_node("replay")
    code = 0
    try:
        replay(node, options)
    except KeyboardInterrupt:
        code = 130
    except ExternalShutdownException:
        code = 1
    except (FileNotFoundError, ValueError) as exc:
        _LOG.error("%s", exc, exc_info=debug)
        code = 2
    except Exception as exc:  # e.g. rosbags' AnyReaderError of a damaged bag
        _LOG.error("cannot replay %s: %s: %s", options.bag, type(exc).__name__, exc, exc_info=debug)
        code = 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code
