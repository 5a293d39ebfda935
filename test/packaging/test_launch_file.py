"""``launch/loopgnn.launch.py`` from the install space, loaded with stand-ins of ``launch`` / ``launch_ros``.

Checks that every executable, parameter file and argument it names exists, and that its parameters are
ones the nodes declare, with values they accept. What ``ros2 launch`` itself does (the real launch_ros
Node, process management) is not exercised: those packages are not wheels.
"""

from __future__ import annotations

import ast
import os
from pathlib import Path
from typing import Any

import launch_standins as ls
import pytest
import yaml
from colcon_workspace import ROOT, Workspace

from loopgnn_ros.core.detector import DetectorConfig
from loopgnn_ros.core.posegraph import PoseGraphConfig
from loopgnn_ros.nodes.detector_config import DetectorNodeConfig, detector_settings
from loopgnn_ros.nodes.params import unflatten
from loopgnn_ros.nodes.pose_graph_config import PoseGraphNodeConfig, pose_graph_settings

pytestmark = pytest.mark.slow

SOURCE = ROOT / "launch" / "loopgnn.launch.py"
ARGUMENTS = {
    "dataset",
    "frontend",
    "params_file",
    "use_sim_time",
    "map_path",
    "graph_path",
    "image",
    "camera_info",
    "odometry",
    "bag",
    "bag_dataset",
    "rate",
}
FRONTENDS = ("openvins", "vins_fusion", "orb_slam3")
#: the dataset parameter files the launch file maps dataset:= to (config/td2.yaml, config/nclt.yaml)
DATASETS = ("td2", "nclt")
DECLARED = {
    "detector": (set(detector_settings()), (DetectorConfig, DetectorNodeConfig)),
    "pose_graph": (set(pose_graph_settings()), (PoseGraphConfig, PoseGraphNodeConfig)),
}


@pytest.fixture(scope="module")
def installed(colcon_ws: Workspace) -> tuple[Workspace, ls.LaunchDescription]:
    path = colcon_ws.install / "loopgnn_ros" / "share" / "loopgnn_ros" / "launch" / "loopgnn.launch.py"
    assert path.is_file(), "the launch file is not installed to share/loopgnn_ros/launch"
    assert path.read_text() == SOURCE.read_text()
    with ls.ament_prefix(colcon_ws.env["AMENT_PREFIX_PATH"]):
        return colcon_ws, ls.load(path)


def _nodes(installed: tuple[Workspace, Any], **given: str) -> list[ls.Node]:
    ws, description = installed
    with ls.ament_prefix(ws.env["AMENT_PREFIX_PATH"]):
        return ls.evaluate(description, given)


def _section(path: str, node: str) -> dict[str, Any]:
    from loopgnn_ros.nodes.param_files import load_parameter_file

    return load_parameter_file(Path(path), node)


def _check_node(ws: Workspace, node: ls.Node) -> None:
    """Check the node's executable, parameter files and parameters against the install space."""
    with ls.ament_prefix(ws.env["AMENT_PREFIX_PATH"]):
        argv = ls.command_line(node)
    assert os.access(argv[0], os.X_OK), f"{argv[0]} is not an executable"
    assert argv[0].startswith(str(ws.install)), argv[0]
    if node.executable == "replay":
        return
    names, classes = DECLARED[node.executable]
    merged: dict[str, Any] = {}
    for entry in node.parameters:
        if isinstance(entry, str):
            assert Path(entry).is_file(), f"{entry} does not exist"
            shipped = Path(entry).resolve().is_relative_to(ws.install.resolve())
            assert shipped or Path(entry).name == "user.yaml", entry
            values = _section(entry, node.name or node.executable)
        else:
            values = dict(entry)
        unknown = set(values) - names - {"use_sim_time"}
        assert not unknown, f"{node.executable} does not declare {sorted(unknown)} ({entry})"
        merged.update(values)
    for cls in classes:  # the nodes' own checks: types, ranges, choices
        unflatten(cls, {k: v for k, v in merged.items() if k != "use_sim_time"})


def test_the_launch_file_uses_only_the_modelled_api() -> None:
    tree = ast.parse(SOURCE.read_text())
    imported = {
        (node.module, alias.name)
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module not in ("__future__",)
        for alias in node.names
    }
    assert imported == {
        ("ament_index_python.packages", "get_package_share_directory"),
        ("launch", "LaunchDescription"),
        ("launch.actions", "DeclareLaunchArgument"),
        ("launch.actions", "OpaqueFunction"),
        ("launch.substitutions", "LaunchConfiguration"),
        ("launch_ros.actions", "Node"),
    }


def test_arguments_are_declared_with_descriptions(installed) -> None:
    declared = ls.arguments(installed[1])
    assert set(declared) == ARGUMENTS
    assert all(arg.description for arg in declared.values())
    assert declared["dataset"].choices == [*DATASETS, "none"]
    assert declared["frontend"].choices == ["none", *FRONTENDS]
    with pytest.raises(ValueError, match="not one of"):
        _nodes(installed, dataset="kitti")
    with pytest.raises(ValueError, match="undeclared"):
        _nodes(installed, camera="/x")


@pytest.mark.parametrize("frontend", FRONTENDS)
def test_frontend_wiring_names_existing_executables_files_and_parameters(installed, frontend) -> None:
    nodes = _nodes(installed, dataset="none", frontend=frontend, map_path="/tmp/m.db", bag="/tmp/b")
    assert [n.executable for n in nodes] == ["detector", "pose_graph", "replay"]
    for node in nodes:
        _check_node(installed[0], node)
    detector, graph, replay = nodes
    frontend_file = str(
        installed[0].install / "loopgnn_ros/share/loopgnn_ros/config/frontends" / f"{frontend}.yaml"
    )
    assert detector.parameters[0] == graph.parameters[0] == frontend_file
    assert detector.parameters[-1] == {"use_sim_time": True, "map_path": "/tmp/m.db"}
    assert graph.parameters[-1] == {"use_sim_time": True}
    assert replay.arguments == ["/tmp/b", "--rate", "1.0", "--wait-subscribers", "60", "--no-progress"]


@pytest.mark.parametrize("dataset", DATASETS)
def test_dataset_argument_maps_to_its_parameter_file(installed, dataset) -> None:
    share = installed[0].install / "loopgnn_ros" / "share" / "loopgnn_ros" / "config"
    assert (share / f"{dataset}.yaml").is_file(), f"config/{dataset}.yaml is not installed"
    nodes = _nodes(installed, dataset=dataset)
    assert [n.executable for n in nodes] == ["detector", "pose_graph"]
    for node in nodes:
        assert node.parameters[0] == str(share / f"{dataset}.yaml")
        _check_node(installed[0], node)


def test_remapping_arguments_move_the_topics_the_files_name(installed) -> None:
    (detector, _graph) = _nodes(installed, dataset="none", image="/cam/image", odometry="/vio/odom")
    assert detector.remappings == [("image", "/cam/image"), ("odometry", "/vio/odom")]
    (detector, _graph) = _nodes(
        installed, dataset="none", frontend="orb_slam3", image="/cam/image", camera_info="/cam/info"
    )
    # compressed transport: the detector subscribes to <image_topic>/compressed
    assert detector.remappings == [
        ("/camera/image_raw/compressed", "/cam/image/compressed"),
        ("/camera/camera_info", "/cam/info"),
    ]
    (detector, graph) = _nodes(installed, dataset="none", use_sim_time="false", graph_path="/tmp/g.db")
    assert detector.parameters == [{"use_sim_time": False}]
    assert graph.parameters == [{"use_sim_time": False, "map_path": "/tmp/g.db"}]


def test_frontend_files_are_installed_and_shipped_alike(installed) -> None:
    share = installed[0].install / "loopgnn_ros" / "share" / "loopgnn_ros" / "config" / "frontends"
    for frontend in FRONTENDS:
        shipped = ROOT / "config" / "frontends" / f"{frontend}.yaml"
        assert (share / f"{frontend}.yaml").read_text() == shipped.read_text()
        data = yaml.safe_load(shipped.read_text())
        assert set(data) == {"detector", "pose_graph"}


@pytest.mark.parametrize("frontend", FRONTENDS)
def test_frontend_extrinsics_agree_between_the_nodes(frontend) -> None:
    import numpy as np

    path = ROOT / "config" / "frontends" / f"{frontend}.yaml"
    detector = unflatten(DetectorNodeConfig, _section(str(path), "detector"))
    graph = unflatten(PoseGraphConfig, _section(str(path), "pose_graph"))
    matrix = np.array(graph.body_t_camera).reshape(4, 4)
    np.testing.assert_allclose(detector.body_t_camera.matrix(), matrix, atol=1e-8)
