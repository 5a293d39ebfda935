"""The README's ``ros2 run`` lines, run as ``ros2 run`` runs them, from the colcon install space."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rviz_config
from colcon_workspace import Workspace, readme_block, ros2_run_argv

from loopgnn_ros.nodes.param_files import load_parameter_file

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DETECTOR_REMAPS = {"/camera/image_raw", "/vio/odometry", "/camera/camera_info"}


@pytest.fixture
def start(colcon_ws: Workspace, ros_domain: int) -> Iterator[Callable[[list[str]], subprocess.Popen[str]]]:
    """Return ``start(argv)`` running argv in the sourced workspace on the test's domain; stop all after."""
    started: list[subprocess.Popen[str]] = []
    env = dict(colcon_ws.env)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env[key] = os.environ[key]

    def _start(argv: list[str]) -> subprocess.Popen[str]:
        process = subprocess.Popen(
            argv, cwd=colcon_ws.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        started.append(process)
        return process

    yield _start
    for process in started:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    for process in started:
        try:
            process.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()


def _readme_lines() -> dict[str, str]:
    lines = [line for line in readme_block("ros2 run").splitlines() if line.strip()]
    return {line.split()[3]: line for line in lines}


def _params_file(argv: list[str], cwd: Path) -> Path:
    return cwd / argv[argv.index("--params-file") + 1]


def _remote_parameters(node: Any, target: str, spin_until: Callable[..., bool]) -> dict[str, Any]:
    """Return every parameter of node ``target`` read over its parameter services."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    assert spin_until(node, client.services_are_ready, timeout_s=60.0), f"{target} has no services"
    listed = client.list_parameters()
    assert spin_until(node, listed.done, timeout_s=20.0)
    names = list(listed.result().result.names)
    values = client.get_parameters(names)
    assert spin_until(node, values.done, timeout_s=20.0)
    return {n: parameter_value_to_python(v) for n, v in zip(names, values.result().values, strict=True)}


def _assert_parameters_are_the_file(params: dict[str, Any], expected: dict[str, Any], who: str) -> None:
    assert expected, f"the parameter file of {who} is empty"
    for name, value in expected.items():
        assert name in params, f"{who} did not declare {name} (in its parameter file)"
        got = params[name]
        if isinstance(value, float):
            assert got == pytest.approx(value), name
        elif isinstance(value, list):
            assert list(got) == pytest.approx(value), name
        else:
            assert got == value, name


def _assert_rviz_topics_are_published(node: Any, spin_until: Callable[..., bool]) -> None:
    """Check that every topic of config/loopgnn.rviz has a publisher of its type and a QoS RViz can read."""
    from rclpy.qos import DurabilityPolicy

    for display in rviz_config.topic_displays(rviz_config.load()):
        assert spin_until(
            node, lambda d=display: node.get_publishers_info_by_topic(d.topic), timeout_s=10.0
        ), f"nothing publishes {display.topic} ({display.name})"
        for info in node.get_publishers_info_by_topic(display.topic):
            assert info.topic_type == display.msgtype, (display, info.topic_type)
            if display.transient_local:
                assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL, display


def test_ros2_run_lines_start_the_nodes_with_their_files_and_remappings(
    colcon_ws: Workspace,
    start: Callable[[list[str]], subprocess.Popen[str]],
    ros_context: Any,
    spin_until: Any,
) -> None:
    import rclpy

    lines = _readme_lines()
    assert set(lines) == {"detector", "pose_graph"}
    argvs = {name: ros2_run_argv(colcon_ws, line) for name, line in lines.items()}
    processes = {name: start(argv) for name, argv in argvs.items()}
    # The same detector line with a changed copy of its file, in another namespace: the file is honoured.
    changed = colcon_ws.root / "detector_changed.yaml"
    text = _params_file(argvs["detector"], colcon_ws.root).read_text()
    assert "\n    max_keypoints: 2048 " in text
    changed.write_text(
        text.replace("\ndetector:\n", "\n/changed/detector:\n").replace(
            "\n    max_keypoints: 2048 ", "\n    max_keypoints: 1000 "
        )
    )
    other = list(argvs["detector"])
    other[other.index("--params-file") + 1] = str(changed)
    processes["changed"] = start([*other, "-r", "__ns:=/changed"])

    node = rclpy.create_node("ros2_run_probe", context=ros_context)
    try:
        wanted = {("detector", "/"), ("pose_graph", "/"), ("detector", "/changed")}
        up = spin_until(node, lambda: wanted <= set(node.get_node_names_and_namespaces()), timeout_s=90.0)
        if not up:
            dead = {k: p.poll() for k, p in processes.items()}
            pytest.fail(f"nodes not up: {node.get_node_names_and_namespaces()}, exit codes {dead}")
        for name in ("detector", "pose_graph"):
            params = _remote_parameters(node, f"/{name}", spin_until)
            expected = load_parameter_file(_params_file(argvs[name], colcon_ws.root), name)
            _assert_parameters_are_the_file(params, expected, name)
        assert _remote_parameters(node, "/changed/detector", spin_until)["max_keypoints"] == 1000

        def subscribed() -> set[str]:
            topics = node.get_subscriber_names_and_types_by_node("detector", "/")
            return {topic for topic, _types in topics}

        deadline = time.monotonic() + 20.0
        while not subscribed() >= DETECTOR_REMAPS and time.monotonic() < deadline:
            spin_until(node, lambda: False, timeout_s=0.2)
        assert subscribed() >= DETECTOR_REMAPS, subscribed()
        assert not {"/image", "/odometry", "/camera_info"} & subscribed()
        changed_topics = {t for t, _ in node.get_subscriber_names_and_types_by_node("detector", "/changed")}
        assert changed_topics >= DETECTOR_REMAPS
        _assert_rviz_topics_are_published(node, spin_until)
    finally:
        node.destroy_node()
    assert all(p.poll() is None for p in processes.values()), "a node exited early"
