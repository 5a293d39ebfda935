"""Beside a VIO front-end: a bag with its topics and frames, replayed through the launch file's wiring.

For OpenVINS, VINS-Fusion and the ORB-SLAM3 wrapper, the installed launch file is evaluated with
``dataset:=none frontend:=<name> params_file:=<tuning> bag:=<bag>`` (stand-ins, see launch_standins.py),
and the command lines its nodes amount to run from the colcon install space over DDS. The bag holds the
front-end's odometry (its body, its frame ids, its stamps), camera topics (raw, or compressed) and
camera_info on its own topic; see frontend_bags.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import launch_standins as ls
import numpy as np
import pytest
import yaml
from colcon_workspace import Workspace
from frontend_bags import FRONTENDS, GROUND_TRUTH, write_frontend_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: the end-to-end test's detector settings (fast enough for a 2-core CI machine, no false loops here)
TUNING = {
    "scorer": "xfeat-ransac",
    "verification.min_inlier_ratio": 0.88,
    "max_rotation_deg": 30.0,
    "max_closures": 1,
    "max_verifications": 5,
    "max_keypoints": 1024,
    "queue_size": 1000,  # keep every keyframe on a loaded machine (CI, 2 cores)
    "num_threads": 1,
    "valid_rows": 464,  # the synthetic td2 camera's hood
}


@pytest.fixture(scope="module")
def source_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from loopgnn_ros.demo.inputs import synth_bag

    return synth_bag(tmp_path_factory.mktemp("bags"), seed=7, laps=2.2, frame_rate_hz=2.0, lap_length_m=60.0)


def _tuning_file(path: Path) -> Path:
    nested: dict[str, Any] = {}
    for name, value in TUNING.items():
        *parents, leaf = name.split(".")
        node = nested
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    path.write_text(yaml.safe_dump({"detector": {"ros__parameters": nested}}))
    return path


class _Listener:
    """Records the detector's keyframes and loop closures, the pose graph's path and /tf."""

    def __init__(self, context: Any) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from loopgnn_interfaces.msg import Keyframe, LoopClosure
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        self.node = rclpy.create_node("frontend_listener", context=context)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.keyframes: list[Any] = []
        self.closures: list[Any] = []
        self.paths: list[Any] = []
        self.tf: list[Any] = []
        self.diagnostics: dict[str, str] = {}
        self.node.create_subscription(Keyframe, "/detector/keyframes", self.keyframes.append, reliable)
        self.node.create_subscription(LoopClosure, "/detector/loop_closures", self.closures.append, reliable)
        self.node.create_subscription(PathMsg, "/pose_graph/path", self.paths.append, latched)
        self.node.create_subscription(TFMessage, "/tf", self.tf.append, QoSProfile(depth=100))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            self.diagnostics.update({kv.key: kv.value for kv in status.values})


def _ground_truth(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return the bag's ground-truth stamps and positions."""
    from rosbags.highlevel import AnyReader

    import msg_adapters as ma

    stamps, positions = [], []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == GROUND_TRUTH]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(ma.header_stamp_ns(msg))
            positions.append(ma.pose_msg_to_matrix(msg.pose.pose)[:3, 3])
    return np.array(stamps), np.array(positions)


def _stop(processes: list[subprocess.Popen[str]]) -> str:
    logs = []
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    for process in processes:
        try:
            out, _ = process.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            out, _ = process.communicate()
        logs.append((out or "")[-3000:])
    return "\n----\n".join(logs)


@pytest.mark.parametrize("name", sorted(FRONTENDS))
def test_a_frontend_bag_through_the_launch_wiring(  # noqa: PLR0917 (pytest fixtures)
    name: str,
    colcon_ws: Workspace,
    source_bag: Path,
    ros_context: Any,
    spin_until: Any,
    tmp_path: Path,
) -> None:
    frontend = FRONTENDS[name]
    bag, dataset_yaml = write_frontend_bag(source_bag, frontend, tmp_path / name)
    launch_file = colcon_ws.install / "loopgnn_ros/share/loopgnn_ros/launch/loopgnn.launch.py"
    given = {
        "dataset": "none",
        "frontend": name,
        "params_file": str(_tuning_file(tmp_path / "user.yaml")),
        "bag": str(bag),
        "bag_dataset": str(dataset_yaml),
        "rate": "1.0",
    }
    with ls.ament_prefix(colcon_ws.env["AMENT_PREFIX_PATH"]):
        nodes = ls.evaluate(ls.load(launch_file), given)
        commands = {node.executable: ls.command_line(node) for node in nodes}
    assert set(commands) == {"detector", "pose_graph", "replay"}
    env = dict(colcon_ws.env)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env[key] = os.environ[key]
    listener = _Listener(ros_context)

    def start(exe: str) -> subprocess.Popen[str]:
        return subprocess.Popen(
            commands[exe], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )

    processes = [start("detector"), start("pose_graph")]
    try:
        # the bag starts once the pose graph and this listener are matched with the detector's keyframes
        # (a reliable, volatile topic: what is published before discovery reaches nobody)
        node = listener.node
        topic = "/detector/keyframes"
        assert spin_until(
            node,
            lambda: node.count_publishers(topic) >= 1 and node.count_subscribers(topic) >= 2,
            timeout_s=90.0,
        ), _stop(processes)
        spin_until(node, lambda: False, timeout_s=1.0)  # the detector's side of the match
        processes.append(start("replay"))
        replay = processes[-1]
        assert spin_until(listener.node, lambda: replay.poll() is not None, timeout_s=240.0), "replay hangs"
        assert replay.returncode == 0, _stop(processes)

        def settled() -> bool:
            count = len(listener.keyframes)
            spin_until(listener.node, lambda: len(listener.keyframes) > count, timeout_s=4.0)
            covered = bool(listener.paths) and len(listener.paths[-1].poses) == len(listener.keyframes)
            return count == len(listener.keyframes) and covered

        assert spin_until(listener.node, settled, timeout_s=120.0), (
            "the detector or pose graph did not finish"
        )
        spin_until(listener.node, lambda: False, timeout_s=0.5)
    finally:
        logs = _stop(processes)
        listener.node.destroy_node()

    keyframes = listener.keyframes
    assert len(keyframes) >= 30, logs
    assert {k.header.frame_id for k in keyframes} == {frontend.odom_frame}
    # loops found, and true ones: their keyframes lie within 4 m of each other in the ground truth
    assert listener.closures, f"no loop closure\n{listener.diagnostics}\n{logs}"
    gt_stamps, gt_positions = _ground_truth(bag)

    def position(stamp: Any) -> np.ndarray:
        stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        return gt_positions[int(np.argmin(np.abs(gt_stamps - stamp_ns)))]

    for closure in listener.closures:
        gap = float(np.linalg.norm(position(closure.query_stamp) - position(closure.match_stamp)))
        assert gap < 4.0, (closure.query_id, closure.match_id, gap)
    # map -> the front-end's odometry frame on /tf
    (transform,) = listener.tf[-1].transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("map", frontend.odom_frame)
