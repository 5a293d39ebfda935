"""Live benchmark: the detector node under replay at several rates, over DDS in an isolated domain.

A synthetic TD2-style drive is written as a bag: ``frames`` keyframes spread over about two laps of the
160 m figure-8 (every third rendered frame, ~1.1 m apart), so the second half of the replay revisits the first
and retrieval, verification and loop closures run as they do on a real revisit. For each offered keyframe
rate and each node mode (pipelined or sequential, verification threads) the ``detector`` and ``replay``
console entry points run as subprocesses on a private ``ROS_DOMAIN_ID`` (locked the same way as the test
fixtures, so concurrent runs never share a domain), on the same machine, and a monitor node in this
process reads ``/diagnostics`` and times the keyframes the node publishes. Every frame is a keyframe
(``keyframe_distance_m`` is tiny), so the offered keyframe rate is the bag's frame rate times the replay
rate. Per run: the sustained rate (published keyframes over the time between the first and the last),
drops, node latency p50 / p95 (extraction to publication; ``in_node`` also counts the wait in the work
queue), closures and the load average. ``sustained_kf_per_s`` is the highest offered rate at which the
first mode (the node's defaults) processed every keyframe and dropped none.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import logging
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.image import prepared_size
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig

__all__ = ["LiveConfig", "LiveMode", "free_domain", "run_live"]

_LOG = logging.getLogger(__name__)

#: verification threads of a live mode named without ``:N`` (the detector's default)
_DEFAULT_THREADS = DetectorConfig().verification_threads

_DOMAIN_RANGE = range(100, 233)
_LOCK_DIR = Path(tempfile.gettempdir()) / "loopgnn_ros_domains"
_DETECTOR = "from loopgnn_ros.nodes.detector_node import main; main()"
_REPLAY = "from loopgnn_ros.nodes.replay_node import main; main()"


@dataclass(frozen=True)
class LiveMode:
    """How the detector node runs in a live run: pipelined or not, and its verification threads."""

    pipelined: bool = True
    verification_threads: int = _DEFAULT_THREADS

    @property
    def name(self) -> str:
        """Return ``pipelined`` / ``sequential``, with ``:N`` unless N is the detector's default threads."""
        base = "pipelined" if self.pipelined else "sequential"
        threads = self.verification_threads
        return base if threads == _DEFAULT_THREADS else f"{base}:{threads}"

    @classmethod
    def parse(cls, text: str) -> LiveMode:
        """Parse a :attr:`name` (``pipelined``, ``sequential``, ``pipelined:1``).

        Raises:
            ValueError: on another word or a bad thread count.
        """
        base, _, threads = text.strip().partition(":")
        if base not in ("pipelined", "sequential") or (threads and not threads.isdigit()):
            raise ValueError(f"a live mode is pipelined or sequential[:threads], got {text!r}")
        count = int(threads) if threads else _DEFAULT_THREADS
        if count < 1:
            raise ValueError(f"verification threads must be >= 1, got {text!r}")
        return cls(base == "pipelined", count)


@dataclass(frozen=True)
class LiveConfig:
    """How the live run is done.

    Attributes:
        frames: keyframes in the replayed bag (every frame one).
        stride: rendered frames per keyframe (3: ~1.1 m apart, 300 keyframes cover ~330 m, two laps).
        rates: offered keyframe rates (kf/s), rising; empty = start at half the rate the offline
            p50 latency allows and multiply by ``step`` until keyframes drop.
        modes: node modes run at every rate, interleaved (the first one gives ``sustained_kf_per_s``).
        step: factor between adaptive rates.
        max_runs: most adaptive rates tried.
        queue_size: the node's work queue (its default: a sustained overload shows as drops within seconds).
        startup_timeout_s: wait at most this long for the node's first diagnostics.
        settle_timeout_s: after the replay ends, wait at most this long for the queue to drain.
        extractor_backend: the node's ``extractor_backend`` (XFeat's network runtime).
        scorer_backend: the node's ``scorer_backend`` (the clique network's runtime).
        image_height: the node's ``image_height`` (0 = from the camera's aspect ratio).
        extractor_threads: the node's ``extractor_threads`` (ONNX Runtime threads of XFeat's network).
    """

    frames: int = 300
    stride: int = 3
    rates: tuple[float, ...] = ()
    modes: tuple[LiveMode, ...] = (LiveMode(),)
    step: float = 1.5
    max_runs: int = 5
    queue_size: int = 8
    startup_timeout_s: float = 90.0
    settle_timeout_s: float = 60.0
    extractor_backend: str = "auto"
    scorer_backend: str = "auto"
    image_height: int = DetectorConfig().image_height
    extractor_threads: int = DetectorNodeConfig().extractor_threads

    @property
    def rendered_frames(self) -> int:
        """Return how many consecutive frames to render for the bag."""
        return self.frames * self.stride


@contextlib.contextmanager
def free_domain() -> Iterator[int]:
    """Hold an exclusive lock on an unused ROS domain id (the test fixtures' scheme) and yield it."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    candidates = list(_DOMAIN_RANGE)
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        handle = (_LOCK_DIR / f"{domain}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"no free ROS domain id in {_DOMAIN_RANGE}: too many ROS runs at once")


class _FrameSequence:
    """The part of a SynthSequence that write_synth_bag reads, over already rendered frames."""

    def __init__(self, name: str, dataset: Any, frames: Sequence[Any]) -> None:
        self.name = name
        self.dataset = dataset
        self._frames = list(frames)
        self.n_frames = len(self._frames)

    def frames(self) -> Iterator[Any]:
        yield from self._frames


class _Monitor:
    """In-process node recording the detector's /diagnostics."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_monitor", context=self.context)
        from loopgnn_interfaces.msg import Keyframe as KeyframeMsg
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.latest: dict[str, str] = {}
        self.max_queue = 0
        self.arrivals: list[float] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(
            KeyframeMsg, "/detector/keyframes", lambda _: self.arrivals.append(time.monotonic()), qos
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diag(self, msg: Any) -> None:
        for status in msg.status:
            if "detector" not in status.name:
                continue
            self.latest = {kv.key: kv.value for kv in status.values}
            self.max_queue = max(self.max_queue, int(self.latest.get("queue_depth", "0")))

    def reset(self) -> None:
        self.latest = {}
        self.max_queue = 0
        self.arrivals = []

    def sustained(self) -> float:
        """Return the published keyframes per second between the first and the last one."""
        if len(self.arrivals) < 2:
            return 0.0
        return (len(self.arrivals) - 1) / max(self.arrivals[-1] - self.arrivals[0], 1e-9)

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def value(self, key: str) -> int:
        try:
            return int(float(self.latest.get(key, "0")))
        except ValueError:
            return 0

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _detector_args(dataset: Any, weights: Path | None, config: LiveConfig, mode: LiveMode) -> list[str]:
    params: dict[str, object] = {
        "extractor_backend": config.extractor_backend,
        "scorer_backend": config.scorer_backend,
        "image_topic": dataset.topics.image,
        "camera_info_topic": dataset.topics.camera_info,
        "odometry_topic": dataset.topics.odometry,
        "valid_rows": int(dataset.valid_rows),
        "keyframe_distance_m": 0.01,
        "queue_size": int(config.queue_size),
        "num_threads": 1,
        "extractor_threads": int(config.extractor_threads),
        "diagnostics_period_s": 0.25,
        "pipeline": str(mode.pipelined).lower(),
        "verification_threads": mode.verification_threads,
        "image_height": int(config.image_height),
    }
    if weights is not None:
        params["weights_path"] = str(weights)
    args = ["--ros-args", "--log-level", "warn"]
    for name, value in params.items():
        args += ["-p", f"{name}:={value}"]
    return args


@dataclass(frozen=True)
class _Setup:
    """What every live run shares."""

    monitor: _Monitor
    env: dict[str, str]
    bag: Path
    dataset: Any
    frame_rate_hz: float
    weights: Path | None
    config: LiveConfig
    log_dir: Path


def _wait_started(setup: _Setup, detector: subprocess.Popen[bytes], log_name: str) -> None:
    deadline = time.monotonic() + setup.config.startup_timeout_s
    while not setup.monitor.latest:
        if detector.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the detector node did not start (see {log_name})")
        setup.monitor.spin(0.2)


def _settle(setup: _Setup) -> None:
    """After the replay, wait until the queue is empty and the counters stopped moving."""
    monitor = setup.monitor
    deadline = time.monotonic() + setup.config.settle_timeout_s
    last, stable_since = (-1, -1), time.monotonic()
    while time.monotonic() < deadline:
        monitor.spin(0.3)
        now = (monitor.value("keyframes"), monitor.value("dropped_keyframes"))
        if now != last:
            last, stable_since = now, time.monotonic()
        idle = monitor.value("queue_depth") == 0 and monitor.value("in_work") == 0
        if idle and time.monotonic() - stable_since > 1.5:
            break


def _one_rate(setup: _Setup, rate_kf_s: float, mode: LiveMode) -> dict[str, Any]:
    monitor = setup.monitor
    monitor.reset()
    log = (setup.log_dir / f"detector_{rate_kf_s:.2f}_{mode.name.replace(':', '_')}.log").open("wb")
    args = _detector_args(setup.dataset, setup.weights, setup.config, mode)
    detector = subprocess.Popen(
        [sys.executable, "-c", _DETECTOR, *args], env=setup.env, stdout=log, stderr=subprocess.STDOUT
    )
    try:
        _wait_started(setup, detector, log.name)
        replay_rate = rate_kf_s / setup.frame_rate_hz
        load_before = os.getloadavg()[0]
        replay = subprocess.Popen(
            [sys.executable, "-c", _REPLAY, str(setup.bag), "--rate", f"{replay_rate:.4f}", "--no-progress"],
            env=setup.env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        started = time.monotonic()
        while replay.poll() is None:
            monitor.spin(0.2)
        replay_s = time.monotonic() - started
        load_replay = os.getloadavg()[0]
        _settle(setup)
    finally:
        _stop(detector)
        log.close()
    processed, dropped = monitor.value("keyframes"), monitor.value("dropped_keyframes")
    skipped = monitor.value("skipped_total")
    latest = monitor.latest
    return {
        "mode": mode.name,
        "pipelined": mode.pipelined,
        "verification_threads": mode.verification_threads,
        "offered_kf_per_s": round(rate_kf_s, 3),
        "replay_rate": round(replay_rate, 4),
        "replay_s": round(replay_s, 2),
        "offered": processed + dropped + skipped,
        "processed": processed,
        "dropped": dropped,
        "skipped": skipped,
        "pairing_unmatched": monitor.value("pairing_unmatched"),
        "sustained_kf_per_s": round(monitor.sustained(), 2),
        "closures": monitor.value("loop_closures"),
        "max_queue_depth": monitor.max_queue,
        "latency_total_ms_p50": float(latest.get("latency_total_ms_p50", "0")),
        "latency_total_ms_p95": float(latest.get("latency_total_ms_p95", "0")),
        "latency_in_node_ms_p50": float(latest.get("latency_in_node_ms_p50", "0")),
        "latency_in_node_ms_p95": float(latest.get("latency_in_node_ms_p95", "0")),
        "load_average_1min": [round(load_before, 2), round(load_replay, 2)],
    }


def _path_length(frames: Sequence[Any]) -> float:
    """Return the ground-truth path length (m) through the frames."""
    positions = [frame.gt_pose[:3, 3] for frame in frames]
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(positions)))


def _clean(run: dict[str, Any]) -> bool:
    return bool(run["dropped"] == 0 and run["processed"] >= run["offered"] > 0)


def _save_weights(scorer: Any, workdir: Path) -> Path | None:
    """Return a checkpoint of a GNN scorer's network the node can load (None for other scorers).

    A scorer loaded from a file gives that file, so the node finds the ONNX export beside it too.
    """
    model = getattr(scorer, "model", None)
    if model is None:
        return None
    source = getattr(scorer, "path", None)
    if source is not None and Path(source).is_file():
        return Path(source)
    from loopgnn_ros.core.model.checkpoint import save_checkpoint

    path = workdir / "bench_scorer.pt"
    save_checkpoint(path, model)
    return path


def run_live(  # noqa: PLR0917 - what a live run needs
    frames: Sequence[Any],
    dataset: Any,
    scorer: Any,
    capacity_kf_s: float,
    config: LiveConfig,
    workdir: Path,
) -> dict[str, Any]:
    """Replay ``frames`` (spread to ``config.frames`` keyframes) at each rate and mode; return the runs.

    With explicit ``config.rates`` every rate runs in every mode, interleaved; adaptive rates stop at the
    first one that drops keyframes.
    """
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    workdir.mkdir(parents=True, exist_ok=True)
    step = max(1, min(config.stride, len(frames) // max(config.frames, 1)))
    kept = list(frames)[::step][: config.frames]
    report = write_synth_bag(
        _FrameSequence("bench_live", dataset, kept),  # type: ignore[arg-type]
        workdir / "live.bag",
        progress=False,
    )
    span_s = (kept[-1].stamp_ns - kept[0].stamp_ns) / 1e9 if len(kept) > 1 else 0.0
    frame_rate = (len(kept) - 1) / span_s if span_s > 0 else float(dataset.frame_rate_hz)
    weights = _save_weights(scorer, workdir)
    adaptive = not config.rates
    rates = list(config.rates) or [
        max(capacity_kf_s * 0.5, 0.05) * config.step**i for i in range(config.max_runs)
    ]
    runs: list[dict[str, Any]] = []
    with free_domain() as domain:
        env = dict(os.environ)
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        env.setdefault("HOME", str(workdir))
        env.setdefault("ROS_LOG_DIR", str(workdir / "ros_log"))
        env.pop("ROS_STATIC_PEERS", None)
        monitor = _Monitor(domain)
        setup = _Setup(monitor, env, report.path, dataset, frame_rate, weights, config, workdir)
        try:
            for rate in rates[: config.max_runs] if adaptive else rates:
                batch = []
                for mode in config.modes:
                    _LOG.info("bench live: offering %.2f keyframes/s, %s", rate, mode.name)
                    batch.append(_one_rate(setup, rate, mode))
                    _LOG.info("bench live: %s (load %s)", batch[-1], batch[-1]["load_average_1min"])
                runs += batch
                if adaptive and not all(_clean(run) for run in batch):
                    break
        finally:
            monitor.close()
    by_mode = {
        mode.name: max([r["offered_kf_per_s"] for r in runs if r["mode"] == mode.name and _clean(r)] or [0.0])
        for mode in config.modes
    }
    first = config.modes[0].name
    return {
        "frames": report.frames,
        "stride": step,
        "frame_rate_hz": round(frame_rate, 3),
        "path_m": round(_path_length(kept), 1),
        "queue_size": config.queue_size,
        "image_size": [int(dataset.width), int(dataset.height)],
        "prepared_size": list(
            prepared_size(
                int(dataset.width), int(dataset.height), DetectorConfig().image_width, config.image_height
            )
        ),
        "modes": [mode.name for mode in config.modes],
        "runs": runs,
        "sustained_kf_per_s": by_mode[first],
        "sustained_mode": first,
        "sustained_by_mode": by_mode,
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
