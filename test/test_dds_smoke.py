"""End-to-end smoke test: a LoopClosure crosses real Fast DDS between two processes intact."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loopgnn_ros.core.geometry import make_pose
from loopgnn_ros.core.types import LoopClosure

pytestmark = pytest.mark.ros

TOPIC = "/loopgnn_smoke/loop_closures"

# Runs in the child process: publish one LoopClosure (built from argv JSON) once a subscriber matched.
PUBLISHER = """
import json, sys, time
import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
from loopgnn_ros.core.types import LoopClosure
import msg_adapters as ma

spec = json.loads(sys.argv[1])
closure = LoopClosure(
    query_id=spec["query_id"], match_id=spec["match_id"],
    query_stamp_ns=spec["query_stamp_ns"], match_stamp_ns=spec["match_stamp_ns"],
    T_query_match=np.array(spec["T"]), metric_scale=spec["metric_scale"],
    covariance=np.array(spec["covariance"]), score=spec["score"],
    inlier_ratio=spec["inlier_ratio"], inliers=spec["inliers"],
)
rclpy.init()
node = rclpy.create_node("smoke_publisher")
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
pub = node.create_publisher(LoopClosureMsg, sys.argv[2], qos)
deadline = time.monotonic() + 30.0
while pub.get_subscription_count() == 0:
    if time.monotonic() > deadline:
        sys.exit("no subscriber matched within 30 s")
    rclpy.spin_once(node, timeout_sec=0.05)
msg = ma.loop_closure_to_msg(closure, "odom", np.array(spec["body_t_camera"]), camera_frame_id="cam_optical")
pub.publish(msg)
print("published", flush=True)
end = time.monotonic() + 30.0
try:
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
except KeyboardInterrupt:
    pass
node.destroy_node()
rclpy.try_shutdown()
"""


def _closure() -> LoopClosure:
    rotation = make_pose([0, 0, 0], [0.1, -0.2, 0.3, 0.9])[:3, :3]
    translation = np.array([0.6, -0.0, 0.8])
    covariance = np.diag([0.5, 0.25, 0.125, 0.01, 0.02, 0.03])
    covariance[0, 1] = covariance[1, 0] = 0.0625
    return LoopClosure(
        query_id=2**40 + 7,
        match_id=12,
        query_stamp_ns=1_700_000_000_123_456_789,
        match_stamp_ns=1_699_999_000_000_000_001,
        T_query_match=make_pose(translation, rotation),
        metric_scale=False,
        covariance=covariance,
        score=0.875,
        inlier_ratio=0.625,
        inliers=321,
    )


def test_loop_closure_crosses_dds_intact(ros_context, ros_process, spin_until):
    import rclpy
    from loopgnn_interfaces.msg import LoopClosure as LoopClosureMsg
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    import msg_adapters as ma

    sent = _closure()
    body_t_camera = make_pose([0.3, 0.0, 1.2], [-0.5, 0.5, -0.5, 0.5])
    spec = {
        "query_id": sent.query_id,
        "match_id": sent.match_id,
        "query_stamp_ns": sent.query_stamp_ns,
        "match_stamp_ns": sent.match_stamp_ns,
        "T": sent.T_query_match.tolist(),
        "metric_scale": sent.metric_scale,
        "covariance": sent.covariance.tolist(),
        "score": sent.score,
        "inlier_ratio": sent.inlier_ratio,
        "inliers": sent.inliers,
        "body_t_camera": body_t_camera.tolist(),
    }
    received: list = []
    node = rclpy.create_node("smoke_subscriber", context=ros_context)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    node.create_subscription(LoopClosureMsg, TOPIC, received.append, qos)

    child = ros_process(["-c", PUBLISHER, json.dumps(spec), TOPIC])
    ok = spin_until(node, lambda: bool(received) or child.poll() is not None, timeout_s=45.0)
    if not received:
        child.terminate()
        out, err = child.communicate(timeout=10)
        pytest.fail(f"no LoopClosure received (ok={ok}); publisher stdout={out!r} stderr={err[-2000:]!r}")
    node.destroy_node()

    msg = received[0]
    got = ma.loop_closure_from_msg(msg)
    assert got.query_id == sent.query_id
    assert got.match_id == sent.match_id
    assert got.query_stamp_ns == sent.query_stamp_ns
    assert got.match_stamp_ns == sent.match_stamp_ns
    np.testing.assert_allclose(got.T_query_match, sent.T_query_match, atol=1e-12)
    assert got.metric_scale is False
    np.testing.assert_array_equal(got.covariance, sent.covariance)
    assert got.score == sent.score
    assert got.inlier_ratio == sent.inlier_ratio
    assert got.inliers == sent.inliers
    np.testing.assert_allclose(ma.body_t_camera_from_msg(msg), body_t_camera, atol=1e-12)
    assert msg.camera_frame_id == "cam_optical"
    assert msg.header.frame_id == "odom"
    assert ma.header_stamp_ns(msg) == sent.query_stamp_ns
