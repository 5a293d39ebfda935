"""Live benchmark: the detector node under replay at rising rates, over DDS in an isolated domain.

A short synthetic TD2-style bag is written; for each offered keyframe rate the ``detector`` and
``replay`` console entry points run as subprocesses on a private ``ROS_DOMAIN_ID`` (locked the same
way as the test fixtures, so concurrent runs never share a domain) and a monitor node in this process
reads ``/diagnostics``. Every frame is a keyframe (``keyframe_distance_m`` is tiny), so the offered
keyframe rate is the bag's frame rate times the replay rate. The highest offered rate at which every
keyframe was processed and none dropped is reported as sustained.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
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

__all__ = ["LiveConfig", "free_domain", "run_live"]

_LOG = logging.getLogger(__name__)

_DOMAIN_RANGE = range(100, 233)
_LOCK_DIR = Path(tempfile.gettempdir()) / "loopgnn_ros_domains"
_DETECTOR = "from loopgnn_ros.nodes.detector_node import main; main()"
_REPLAY = "from loopgnn_ros.nodes.replay_node import main; main()"


@dataclass(frozen=True)
class LiveConfig:
    """How the live run is done.

    Attributes:
        frames: consecutive frames in the replayed bag (every one a keyframe).
        rates: offered keyframe rates (kf/s) to try, rising; empty = start at half the rate the offline
            p50 latency allows and multiply by ``step`` until keyframes drop.
        step: factor between adaptive rates.
        max_runs: most rates tried.
        queue_size: the node's work queue (small, so an overload shows as drops quickly).
        startup_timeout_s: wait at most this long for the node's first diagnostics.
        settle_timeout_s: after the replay ends, wait at most this long for the queue to drain.
    """

    frames: int = 30
    rates: tuple[float, ...] = ()
    step: float = 1.5
    max_runs: int = 5
    queue_size: int = 2
    startup_timeout_s: float = 90.0
    settle_timeout_s: float = 60.0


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
        self.latest: dict[str, str] = {}
        self.max_queue = 0
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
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


def _detector_args(dataset: Any, weights: Path | None, queue_size: int) -> list[str]:
    params = {
        "image_topic": dataset.topics.image,
        "camera_info_topic": dataset.topics.camera_info,
        "odometry_topic": dataset.topics.odometry,
        "valid_rows": int(dataset.valid_rows),
        "keyframe_distance_m": 0.01,
        "queue_size": int(queue_size),
        "num_threads": 1,
        "diagnostics_period_s": 0.25,
    }
    if weights is not None:
        params["weights_path"] = str(weights)
    args = ["--ros-args", "--log-level", "warn"]
    for name, value in params.items():
        args += ["-p", f"{name}:={value}"]
    return args


def _one_rate(  # noqa: PLR0917 - internal
    monitor: _Monitor,
    env: dict[str, str],
    bag: Path,
    dataset: Any,
    weights: Path | None,
    rate_kf_s: float,
    config: LiveConfig,
    log_dir: Path,
) -> dict[str, Any]:
    monitor.reset()
    log = (log_dir / f"detector_{rate_kf_s:.2f}.log").open("wb")
    detector = subprocess.Popen(
        [sys.executable, "-c", _DETECTOR, *_detector_args(dataset, weights, config.queue_size)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + config.startup_timeout_s
        while not monitor.latest:
            if detector.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the detector node did not start (see {log.name})")
            monitor.spin(0.2)
        replay_rate = rate_kf_s / dataset.frame_rate_hz
        replay = subprocess.Popen(
            [sys.executable, "-c", _REPLAY, str(bag), "--rate", f"{replay_rate:.4f}", "--no-progress"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        started = time.monotonic()
        while replay.poll() is None:
            monitor.spin(0.2)
        replay_s = time.monotonic() - started
        deadline = time.monotonic() + config.settle_timeout_s
        last, stable_since = (-1, -1), time.monotonic()
        while time.monotonic() < deadline:
            monitor.spin(0.3)
            now = (monitor.value("keyframes"), monitor.value("dropped_keyframes"))
            if now != last:
                last, stable_since = now, time.monotonic()
            if monitor.value("queue_depth") == 0 and time.monotonic() - stable_since > 1.5:
                break
    finally:
        _stop(detector)
        log.close()
    processed, dropped = monitor.value("keyframes"), monitor.value("dropped_keyframes")
    skipped = monitor.value("skipped_total")
    return {
        "offered_kf_per_s": round(rate_kf_s, 3),
        "replay_rate": round(replay_rate, 4),
        "replay_s": round(replay_s, 2),
        "offered": processed + dropped + skipped,
        "processed": processed,
        "dropped": dropped,
        "skipped": skipped,
        "max_queue_depth": monitor.max_queue,
        "latency_total_ms_p50": float(monitor.latest.get("latency_total_ms_p50", "0")),
        "latency_total_ms_p95": float(monitor.latest.get("latency_total_ms_p95", "0")),
    }


def _save_weights(scorer: Any, workdir: Path) -> Path | None:
    """Write a GNN scorer's network to a checkpoint the node can load (None for other scorers)."""
    model = getattr(scorer, "model", None)
    if model is None:
        return None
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
    """Replay ``frames`` at rising keyframe rates through the detector node; return the runs."""
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    workdir.mkdir(parents=True, exist_ok=True)
    report = write_synth_bag(
        _FrameSequence("bench_live", dataset, frames),  # type: ignore[arg-type]
        workdir / "live.bag",
        progress=False,
    )
    weights = _save_weights(scorer, workdir)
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
        old_domain = os.environ.get("ROS_DOMAIN_ID")
        monitor = _Monitor(domain)
        try:
            for rate in rates[: config.max_runs]:
                _LOG.info("bench live: offering %.2f keyframes/s", rate)
                run = _one_rate(monitor, env, report.path, dataset, weights, rate, config, workdir)
                runs.append(run)
                _LOG.info("bench live: %s", run)
                if run["dropped"] > 0 or run["processed"] < run["offered"]:
                    break
        finally:
            monitor.close()
            if old_domain is not None:
                os.environ["ROS_DOMAIN_ID"] = old_domain
    ok = [r["offered_kf_per_s"] for r in runs if r["dropped"] == 0 and r["processed"] >= r["offered"] > 0]
    return {
        "frames": report.frames,
        "queue_size": config.queue_size,
        "image_size": [int(dataset.width), int(dataset.height)],
        "runs": runs,
        "sustained_kf_per_s": max(ok) if ok else 0.0,
    }
