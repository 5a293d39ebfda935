"""Live demo session: an rclpy collector in an isolated domain plus the node processes."""

from __future__ import annotations

import logging
import subprocess
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.demo.processes import NodeProcess, console_script, random_domain_id, ros_env

__all__ = ["LiveRun", "LiveSession"]

_LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass
class LiveRun:
    """What a live session received."""

    keyframes: dict[int, tuple[int, FloatArray]] = field(default_factory=dict)  # id -> (stamp, T_odom_body)
    closures: list[Any] = field(default_factory=list)  # core LoopClosure
    diagnostics: dict[str, str] = field(default_factory=dict)
    path: list[tuple[int, FloatArray]] = field(default_factory=list)  # (stamp, T_map_body), optimised


class LiveSession:
    """An rclpy collector in an isolated domain, plus the detector / pose_graph / replay processes."""

    def __init__(self, workdir: Path, domain_id: int | None = None) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.domain_id = random_domain_id() if domain_id is None else int(domain_id)
        self.env = ros_env(self.domain_id)
        self.result = LiveRun()
        self.processes: list[NodeProcess] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._context: Any = None
        self._node: Any = None
        self._thread: threading.Thread | None = None
        self._received_at = time.monotonic()

    # ------------------------------------------------------------------ collector
    def start_collector(self, detector_ns: str = "/detector", path_topic: str = "/pose_graph/path") -> None:
        """Start the in-process collector node (its own rclpy context, spun in a thread)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        import msg_adapters as ma

        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=self.domain_id)
        node = rclpy.create_node("loopgnn_demo_collector", context=self._context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)

        def on_keyframe(msg: Any) -> None:
            kf = ma.keyframe_from_msg(msg)
            with self._lock:
                self.result.keyframes[kf.id] = (kf.stamp_ns, kf.pose)
                self._received_at = time.monotonic()

        def on_closure(msg: Any) -> None:
            closure = ma.loop_closure_from_msg(msg)
            with self._lock:
                self.result.closures.append(closure)

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                if "loop closure detector" in status.name:
                    with self._lock:
                        self.result.diagnostics = {kv.key: kv.value for kv in status.values}

        def on_path(msg: Any) -> None:
            poses = [(ma.stamp_to_ns(p.header.stamp), ma.pose_msg_to_matrix(p.pose)) for p in msg.poses]
            with self._lock:
                self.result.path = poses

        node.create_subscription(KeyframeMsg, f"{detector_ns}/keyframes", on_keyframe, qos)
        node.create_subscription(LoopClosureMsg, f"{detector_ns}/loop_closures", on_closure, qos)
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        node.create_subscription(PathMsg, path_topic, on_path, 10)
        executor = SingleThreadedExecutor(context=self._context)
        executor.add_node(node)
        self._node = node

        def spin() -> None:
            while not self._stop.is_set() and self._context.ok():
                try:
                    executor.spin_once(timeout_sec=0.1)
                except Exception:  # a bad message must not end the collection
                    _LOG.exception("collector callback failed")

        self._thread = threading.Thread(target=spin, name="demo-collector", daemon=True)
        self._thread.start()

    def subscriber_count(self, topic: str) -> int:
        """Return how many subscriptions the graph has on ``topic`` (the collector's own included)."""
        return int(self._node.count_subscribers(topic)) if self._node is not None else 0

    def publisher_count(self, topic: str) -> int:
        """Return how many publishers the graph has on ``topic``."""
        return int(self._node.count_publishers(topic)) if self._node is not None else 0

    def wait_for_nodes(self, with_graph: bool, watch: Sequence[NodeProcess], timeout: float = 120.0) -> None:
        """Wait until the detector publishes keyframes and (if started) pose_graph subscribes to them."""
        topic = "/detector/keyframes"
        need = 2 if with_graph else 1

        def ready() -> bool:
            return self.publisher_count(topic) >= 1 and self.subscriber_count(topic) >= need

        self.wait_for(ready, timeout, "the detector and pose_graph nodes to start", watch)

    # ------------------------------------------------------------------ processes
    def start_node(self, name: str, script: str, args: Sequence[str]) -> NodeProcess:
        """Start a console script as a separate process in this session's domain."""
        proc = NodeProcess(
            name, [*console_script(script), *args], self.env, self.workdir / f"{name}.log"
        ).start()
        self.processes.append(proc)
        return proc

    def wait_for(self, condition: Any, timeout: float, what: str, watch: Sequence[NodeProcess] = ()) -> None:
        """Wait until ``condition()`` holds.

        Raises:
            TimeoutError: after ``timeout`` seconds, or RuntimeError if a watched process died.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return
            for proc in watch:
                if not proc.running():
                    raise RuntimeError(f"{proc.name} exited while waiting for {what}:\n{proc.tail()}")
            time.sleep(0.1)
        raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")

    def replay(
        self,
        bag: Path,
        *,
        rate: float,
        start: float = 0.0,
        duration: float | None = None,
        timeout: float = 300.0,
        progress: bool = True,
    ) -> None:
        """Run ``replay`` on the bag and wait for it to finish.

        Raises:
            RuntimeError: if replay fails; TimeoutError if it takes longer than ``timeout``.
        """
        args = [
            str(bag),
            "--dataset",
            "td2",
            "--rate",
            str(rate),
            "--start",
            str(start),
            "--wait-subscribers",
            "60",
        ]
        if duration is not None:
            args += ["--duration", str(duration)]
        if not progress:
            args.append("--no-progress")
        log = self.workdir / "replay.log"
        with log.open("ab") as stream:
            proc = subprocess.run(
                [*console_script("replay"), *args],
                env=self.env,
                stdout=stream,
                stderr=None if progress else stream,
                timeout=timeout,
                check=False,
            )
        if proc.returncode != 0:
            raise RuntimeError(f"replay exited with {proc.returncode}; see {log}")

    def wait_idle(self, expected_min: int = 1, quiet_s: float = 3.0, timeout: float = 120.0) -> None:
        """Wait until the detector's queue is empty and no keyframe arrived for ``quiet_s`` seconds."""

        def idle() -> bool:
            with self._lock:
                depth = int(self.result.diagnostics.get("queue_depth", "1"))
                count = len(self.result.keyframes)
                quiet = time.monotonic() - self._received_at > quiet_s
            return depth == 0 and quiet and count >= expected_min

        self.wait_for(idle, timeout, "the detector to finish its queue")

    def wait_for_path(self, timeout: float = 30.0) -> bool:
        """Wait until the optimised path covers every keyframe received; return False on timeout."""
        with self._lock:
            stamps = {stamp for stamp, _ in self.result.keyframes.values()}

        def covered() -> bool:
            with self._lock:
                have = {stamp for stamp, _ in self.result.path}
            return stamps <= have

        try:
            self.wait_for(covered, timeout, "the optimised path")
        except TimeoutError as exc:
            _LOG.warning("%s", exc)
            return False
        return True

    def snapshot(self) -> LiveRun:
        """Return a copy of what was received so far."""
        with self._lock:
            return LiveRun(
                keyframes=dict(self.result.keyframes),
                closures=list(self.result.closures),
                diagnostics=dict(self.result.diagnostics),
                path=list(self.result.path),
            )

    def close(self) -> None:
        """Stop every process and the collector."""
        for proc in reversed(self.processes):
            proc.stop()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._node is not None:
            self._node.destroy_node()
        if self._context is not None:
            import rclpy

            rclpy.try_shutdown(context=self._context)

    def __enter__(self) -> LiveSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
