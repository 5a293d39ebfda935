"""``loopgnn demo``: run ``detector`` and ``pose_graph`` on a synthetic TD2 bag over DDS and score them.

Generates (or reuses) a synthetic td2 bag with a few laps, starts both nodes as separate processes in
an isolated random ROS domain, replays the bag into them with ``replay``, collects keyframes, loop
closures, diagnostics and the optimised path, and writes ``demo_output/``: ``summary.json``, the
ground-truth, odometry and optimised trajectories as TUM files, ``loop_closures.csv`` and a plot.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "LiveRun",
    "LiveSession",
    "NodeProcess",
    "add_arguments",
    "ate_m",
    "console_script",
    "ground_truth_poses",
    "run",
]

_LOG = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

DEMO_SEED = 7
DEMO_LAPS = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo's options."""
    parser.add_argument("--output", type=Path, default=Path("demo_output"), help="output folder")
    parser.add_argument("--cache", type=Path, default=None, help="bag cache (default ~/.cache/loopgnn_ros)")
    parser.add_argument("--laps", type=float, default=DEMO_LAPS, help="laps of the synthetic course")
    parser.add_argument("--lap-length", type=float, default=None, help="lap length in m (default: td2's)")
    parser.add_argument("--frame-rate", type=float, default=2.0, help="camera rate of the synthetic bag (Hz)")
    parser.add_argument("--seed", type=int, default=DEMO_SEED, help="seed of the synthetic world")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    parser.add_argument("--scorer", default="loopgnn", help="loopgnn | pair-netvlad | xfeat-ransac | vlad")
    parser.add_argument("--timeout", type=float, default=280.0, help="give up after this many seconds")


_ENTRY_POINTS = {
    "detector": "loopgnn_ros.nodes.detector_node",
    "pose_graph": "loopgnn_ros.nodes.pose_graph_node",
    "replay": "loopgnn_ros.nodes.replay_node",
}


def console_script(name: str) -> list[str]:
    """Return the command of a console script: the venv's (or PATH's) script, else ``python -c`` its main.

    Raises:
        KeyError: if ``name`` is not one of the package's node scripts.
    """
    local = Path(sys.executable).parent / name
    if local.is_file():
        return [str(local)]
    found = shutil.which(name)
    if found is not None:
        return [found]
    module = _ENTRY_POINTS[name]
    return [sys.executable, "-c", f"import sys; from {module} import main; sys.argv[0] = {name!r}; main()"]


def _ros_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = str(Path(__file__).resolve().parents[2])  # so that a checkout without `pip install -e` works
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    env.setdefault("HOME", "/root")
    env.setdefault("ROS_LOG_DIR", "/tmp/roslog")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def random_domain_id() -> int:
    """Return a random ROS domain id away from 0 and the tests' 100..232 (isolates the demo's traffic)."""
    return random.SystemRandom().randint(20, 99)


@dataclass
class NodeProcess:
    """A node started as a separate process, with its output in a log file."""

    name: str
    command: list[str]
    env: dict[str, str]
    log_path: Path
    process: subprocess.Popen[bytes] | None = None

    def start(self) -> NodeProcess:
        """Start the process."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(self.command, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        _LOG.info("started %s (pid %d), log %s", self.name, self.process.pid, self.log_path)
        return self

    def running(self) -> bool:
        """Return True while the process is alive."""
        return self.process is not None and self.process.poll() is None

    def stop(self, timeout: float = 30.0) -> int | None:
        """Stop with SIGINT (a clean rclpy shutdown), escalating to SIGTERM then SIGKILL."""
        proc = self.process
        if proc is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout if sig == signal.SIGINT else 5.0)
            except subprocess.TimeoutExpired:
                _LOG.warning("%s did not stop on %s", self.name, sig.name)
        return proc.poll()

    def tail(self, lines: int = 30) -> str:
        """Return the last lines of the log."""
        if not self.log_path.is_file():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


def ros_args(
    params: Mapping[str, bool | int | float | str], remaps: Mapping[str, str] | None = None
) -> list[str]:
    """Return ``--ros-args`` arguments setting parameters and remappings."""
    out = ["--ros-args"]
    for name, value in params.items():
        text = ("true" if value else "false") if isinstance(value, bool) else str(value)
        if isinstance(value, str):
            text = json.dumps(value) if (value == "" or value.lower() in ("true", "false")) else value
        out += ["-p", f"{name}:={text}"]
    for src, dst in (remaps or {}).items():
        out += ["-r", f"{src}:={dst}"]
    return out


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
        self.env = _ros_env(self.domain_id)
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

    def call_trigger(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        """Call a std_srvs/Trigger service and return (success, message)."""
        from std_srvs.srv import Trigger

        client = self._node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return False, f"service {service} not available"
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.05)
            if not future.done():
                return False, f"service {service} did not answer"
            response = future.result()
            return bool(response.success), str(response.message)
        finally:
            self._node.destroy_client(client)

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


# ---------------------------------------------------------------------- evaluation
def ground_truth_poses(bag: Path, dataset: str = "td2") -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Return ``(stamps [N], poses [N x 4 x 4])`` of the dataset's ground-truth topic in a bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    import msg_adapters as ma
    from loopgnn_ros.data.datasets import load_dataset_config

    topic = load_dataset_config(dataset).topics.ground_truth
    stamps: list[int] = []
    poses: list[FloatArray] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            stamps.append(ma.stamp_to_ns(msg.header.stamp))
            poses.append(ma.pose_msg_to_matrix(msg.pose.pose))
    if not stamps:
        raise ValueError(f"{bag} has no ground truth on {topic}")
    order = np.argsort(stamps)
    return np.asarray(stamps, dtype=np.int64)[order], np.asarray(poses)[order]


def nearest_poses(stamps: npt.NDArray[np.int64], poses: FloatArray, query: Sequence[int]) -> FloatArray:
    """Return the pose whose stamp is nearest to each query stamp."""
    q = np.asarray(query, dtype=np.int64)
    idx = np.clip(np.searchsorted(stamps, q), 1, len(stamps) - 1)
    left = np.abs(q - stamps[idx - 1]) <= np.abs(stamps[idx] - q)
    return poses[np.where(left, idx - 1, idx)]


def _trajectory(stamps: Sequence[int], poses: FloatArray) -> Any:
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(
        poses_se3=[np.asarray(p, dtype=np.float64) for p in poses],
        timestamps=np.asarray(stamps, dtype=np.float64) / 1e9,
    )


def ate_m(reference: FloatArray, estimate: FloatArray, stamps: Sequence[int]) -> tuple[float, FloatArray]:
    """Return the ATE RMSE (m) of ``estimate`` SE(3)-aligned to ``reference``, and the aligned poses."""
    from evo.core import metrics

    ref = _trajectory(stamps, reference)
    est = _trajectory(stamps, estimate)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse)), np.asarray(est.poses_se3)


def write_tum(path: Path, stamps: Sequence[int], poses: FloatArray) -> None:
    """Write poses as a TUM trajectory (``t x y z qx qy qz qw``)."""
    from loopgnn_ros.core.geometry import matrix_to_quaternion

    with path.open("w", encoding="utf-8") as stream:
        for stamp, pose in zip(stamps, poses, strict=True):
            q = matrix_to_quaternion(pose[:3, :3])
            t = pose[:3, 3]
            values = [f"{v:.6f}" for v in t] + [f"{v:.8f}" for v in q]
            stream.write(f"{stamp / 1e9:.9f} {' '.join(values)}\n")


@dataclass(frozen=True)
class Evaluation:
    """Scores of a live run against ground truth."""

    ids: list[int]
    stamps: list[int]
    gt: FloatArray
    odometry: FloatArray
    optimized: FloatArray
    odometry_aligned: FloatArray
    optimized_aligned: FloatArray
    true_closure: list[bool]
    ate_odometry_m: float
    ate_optimized_m: float


def evaluate_run(live: LiveRun, bag: Path, dataset: str = "td2") -> Evaluation:
    """Score a live run: closures against ground truth, ATE of odometry and of the optimised path.

    Raises:
        ValueError: if no keyframes were received or the optimised path is missing.
    """
    from loopgnn_ros.data.labels import is_loop

    if not live.keyframes:
        raise ValueError("no keyframes were received from the detector")
    ids = sorted(live.keyframes)
    stamps = [live.keyframes[i][0] for i in ids]
    odometry = np.asarray([live.keyframes[i][1] for i in ids])
    gt_stamps, gt_poses = ground_truth_poses(bag, dataset)
    gt = nearest_poses(gt_stamps, gt_poses, stamps)
    by_stamp = dict(live.path)
    optimized = np.asarray([by_stamp.get(s, live.keyframes[i][1]) for i, s in zip(ids, stamps, strict=True)])
    missing = sum(1 for s in stamps if s not in by_stamp)
    if missing:
        _LOG.warning(
            "%d of %d keyframes are missing from the optimised path: odometry used", missing, len(ids)
        )
    index = {kf: k for k, kf in enumerate(ids)}
    truth = [
        bool(
            c.query_id in index
            and c.match_id in index
            and is_loop(gt[index[c.query_id]], gt[index[c.match_id]])
        )
        for c in live.closures
    ]
    ate_odo, odo_aligned = ate_m(gt, odometry, stamps)
    ate_opt, opt_aligned = ate_m(gt, optimized, stamps)
    return Evaluation(ids, stamps, gt, odometry, optimized, odo_aligned, opt_aligned, truth, ate_odo, ate_opt)


def plot_run(path: Path, evaluation: Evaluation, live: LiveRun) -> None:
    """Plot the three trajectories (top view) with loop edges coloured true (green) / false (red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = evaluation
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.plot(ev.gt[:, 0, 3], ev.gt[:, 1, 3], color="black", lw=1.5, label="ground truth")
    ax.plot(
        ev.odometry_aligned[:, 0, 3],
        ev.odometry_aligned[:, 1, 3],
        color="tab:orange",
        lw=1.0,
        label=f"odometry (ATE {ev.ate_odometry_m:.2f} m)",
    )
    ax.plot(
        ev.optimized_aligned[:, 0, 3],
        ev.optimized_aligned[:, 1, 3],
        color="tab:blue",
        lw=1.0,
        label=f"optimised (ATE {ev.ate_optimized_m:.2f} m)",
    )
    index = {kf: k for k, kf in enumerate(ev.ids)}
    shown = {True: False, False: False}
    for closure, ok in zip(live.closures, ev.true_closure, strict=True):
        if closure.query_id not in index or closure.match_id not in index:
            continue
        a, b = ev.gt[index[closure.query_id], :3, 3], ev.gt[index[closure.match_id], :3, 3]
        label = None if shown[ok] else ("true loop" if ok else "false loop")
        shown[ok] = True
        ax.plot(
            [a[0], b[0]], [a[1], b[1]], color="tab:green" if ok else "tab:red", lw=0.8, alpha=0.7, label=label
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("loopgnn demo: synthetic td2")
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(out: Path, live: LiveRun, ev: Evaluation) -> dict[str, Any]:
    """Write the demo's files and return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / "ground_truth.tum", ev.stamps, ev.gt)
    write_tum(out / "odometry.tum", ev.stamps, ev.odometry)
    write_tum(out / "optimized.tum", ev.stamps, ev.optimized)
    with (out / "loop_closures.csv").open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(
            [
                "query_id",
                "match_id",
                "query_stamp_ns",
                "match_stamp_ns",
                "score",
                "inlier_ratio",
                "inliers",
                "true_positive",
            ]
        )
        for c, ok in zip(live.closures, ev.true_closure, strict=True):
            writer.writerow(
                [
                    c.query_id,
                    c.match_id,
                    c.query_stamp_ns,
                    c.match_stamp_ns,
                    f"{c.score:.4f}",
                    f"{c.inlier_ratio:.4f}",
                    c.inliers,
                    int(ok),
                ]
            )
    plot_run(out / "trajectories.png", ev, live)
    diag = live.diagnostics
    summary = {
        "keyframes": len(ev.ids),
        "loop_closures": len(live.closures),
        "true_positives": int(sum(ev.true_closure)),
        "false_positives": int(len(ev.true_closure) - sum(ev.true_closure)),
        "ate_odometry_m": round(ev.ate_odometry_m, 4),
        "ate_optimized_m": round(ev.ate_optimized_m, 4),
        "latency_ms_p50": float(diag.get("latency_total_ms_p50", "nan")),
        "latency_ms_p95": float(diag.get("latency_total_ms_p95", "nan")),
        "dropped_keyframes": int(diag.get("dropped_keyframes", "0")),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


# ---------------------------------------------------------------------- the command
def detector_params(
    dataset: str = "td2", overrides: Mapping[str, bool | int | float | str] | None = None
) -> dict[str, bool | int | float | str]:
    """Return the detector parameters for a dataset's topics and camera (plus overrides)."""
    from scipy.spatial.transform import Rotation

    from loopgnn_ros.data.datasets import load_dataset_config

    cfg = load_dataset_config(dataset)
    rpy = Rotation.from_matrix(cfg.body_t_camera[:3, :3]).as_euler("xyz", degrees=True)
    params: dict[str, bool | int | float | str] = {
        "use_sim_time": True,
        "image_topic": cfg.topics.image,
        "camera_info_topic": cfg.topics.camera_info,
        "odometry_topic": cfg.topics.odometry,
        "valid_rows": cfg.valid_rows if cfg.valid_rows < cfg.height else 0,
        "keyframe_distance_m": cfg.keyframe_distance_m,
        "pairing_tolerance_s": cfg.pairing_tolerance_ns / 1e9,
        "retrieval.retrieval_ratio": cfg.retrieval_ratio,
        "body_t_camera.x": float(cfg.body_t_camera[0, 3]),
        "body_t_camera.y": float(cfg.body_t_camera[1, 3]),
        "body_t_camera.z": float(cfg.body_t_camera[2, 3]),
        "body_t_camera.roll_deg": float(rpy[0]),
        "body_t_camera.pitch_deg": float(rpy[1]),
        "body_t_camera.yaw_deg": float(rpy[2]),
        "num_threads": 1,
    }
    params.update(overrides or {})
    return params


def pose_graph_params(**overrides: bool | int | float | str) -> dict[str, bool | int | float | str]:
    """Return the pose_graph parameters of a live session (plus overrides)."""
    params: dict[str, bool | int | float | str] = {"use_sim_time": True}
    params.update(overrides)
    return params


def pose_graph_available() -> bool:
    """Return True if POSEGRAPH's node is built (not the placeholder)."""
    node_file = Path(__file__).resolve().parents[1] / "nodes" / "pose_graph_node.py"
    return node_file.is_file() and "not built yet" not in node_file.read_text(encoding="utf-8")


def demo_sequence(
    *, seed: int, laps: float, frame_rate_hz: float = 2.0, lap_length_m: float | None = None
) -> Any:
    """Return the demo's synthetic sequence: ``laps`` laps of the td2 figure-8, camera at ``frame_rate_hz``.

    The camera rate is lowered from the preset's 10 Hz so that a few laps render and run within minutes
    (frames are then about 2 m apart, every frame a keyframe); ``lap_length_m`` shortens the course.
    """
    from dataclasses import replace

    from loopgnn_ros.data.datasets import load_dataset_config
    from loopgnn_ros.data.synth.generator import PRESETS, SynthSequence

    config = replace(load_dataset_config("td2"), frame_rate_hz=frame_rate_hz)
    preset = PRESETS["td2"]
    if lap_length_m is not None:
        preset = replace(preset, motion=replace(preset.motion, lap_length_m=lap_length_m))
    lap_s = preset.motion.lap_length_m / preset.motion.mean_speed
    n_frames = round(laps * lap_s * frame_rate_hz)
    return SynthSequence(
        name=f"demo_td2_{seed:04d}",
        dataset=config,
        seed=int(seed),
        split="test",
        n_frames=n_frames,
        trajectory=preset.trajectory,
        preset=preset,
    )


def synth_bag(
    cache: Path, *, seed: int, laps: float, frame_rate_hz: float = 2.0, lap_length_m: float | None = None
) -> Path:
    """Return a cached synthetic td2 bag (ROS 1) of the demo sequence, writing it on first use."""
    from loopgnn_ros.data.synth.bagwriter import write_synth_bag

    lap_tag = "" if lap_length_m is None else f"_lap{lap_length_m:g}"
    path = cache / f"demo_td2_seed{seed}_laps{laps:g}_{frame_rate_hz:g}hz{lap_tag}.bag"
    if path.exists():
        _LOG.info("reusing the cached synthetic bag %s", path)
        return path
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f".partial_{os.getpid()}_{path.name}"
    if tmp.exists():
        tmp.unlink()
    sequence = demo_sequence(seed=seed, laps=laps, frame_rate_hz=frame_rate_hz, lap_length_m=lap_length_m)
    _LOG.info("writing a synthetic td2 bag (%d frames, %g laps) to %s", sequence.n_frames, laps, path)
    report = write_synth_bag(sequence, tmp, fmt="ros1")
    Path(report.path).rename(path)
    return path


def default_cache() -> Path:
    """Return ~/.cache/loopgnn_ros if writable, else demo_output/cache."""
    home = Path(os.environ.get("HOME", "/root")) / ".cache" / "loopgnn_ros"
    try:
        home.mkdir(parents=True, exist_ok=True)
        return home
    except OSError:
        return Path("demo_output") / "cache"


#: demo settings: the loop definition's rotation limit, the nearest verified view only, a strict
#: inlier ratio, and fewer keypoints / verifications to fit the time budget on a shared CPU
DEMO_DETECTOR: dict[str, bool | int | float | str] = {
    "verification.min_inlier_ratio": 0.88,
    "max_rotation_deg": 30.0,
    "max_closures": 1,
    "max_verifications": 5,
    "max_keypoints": 1024,
    "queue_size": 64,
}


def run(args: argparse.Namespace) -> int:
    """Run the demo and print its summary."""
    started = time.monotonic()
    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    cache = args.cache or default_cache()
    bag = synth_bag(
        cache, seed=args.seed, laps=args.laps, frame_rate_hz=args.frame_rate, lap_length_m=args.lap_length
    )
    with_graph = pose_graph_available()
    if not with_graph:
        print("pose_graph is not built yet: the demo runs the detector alone (optimised = odometry)")
    workdir = out / "logs"
    with LiveSession(workdir) as session:
        print(f"ROS_DOMAIN_ID={session.domain_id}; logs in {workdir}")
        session.start_collector()
        params = detector_params("td2", {"scorer": args.scorer, **DEMO_DETECTOR})
        watch = [session.start_node("detector", "detector", ros_args(params, {"__node": "detector"}))]
        if with_graph:
            graph_args = ros_args(pose_graph_params(), {"__node": "pose_graph"})
            watch.append(session.start_node("pose_graph", "pose_graph", graph_args))
        session.wait_for_nodes(with_graph, watch)
        remaining = args.timeout - (time.monotonic() - started)
        session.replay(bag, rate=args.rate, timeout=max(remaining, 10.0))
        try:
            session.wait_idle(timeout=max(args.timeout - (time.monotonic() - started), 10.0))
        except TimeoutError as exc:
            print(f"warning: {exc}; scoring what arrived so far (the machine is too slow for --rate)")
        if with_graph:
            session.wait_for_path()
        live = session.snapshot()
    evaluation = evaluate_run(live, bag)
    summary = write_outputs(out, live, evaluation)
    print(
        f"demo: {summary['keyframes']} keyframes, {summary['loop_closures']} loop closures "
        f"({summary['true_positives']} true, {summary['false_positives']} false); ATE odometry "
        f"{summary['ate_odometry_m']:.3f} m -> optimised {summary['ate_optimized_m']:.3f} m; latency p50 "
        f"{summary['latency_ms_p50']:.0f} ms, p95 {summary['latency_ms_p95']:.0f} ms; "
        f"{time.monotonic() - started:.0f} s. Output in {out}/"
    )
    return 0
