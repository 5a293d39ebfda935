"""Start ``detector`` and ``pose_graph`` (and optionally ``replay`` a bag) with one command.

    ros2 launch loopgnn_ros loopgnn.launch.py dataset:=td2 bag:=/data/td2.bag
    ros2 launch loopgnn_ros loopgnn.launch.py dataset:=none frontend:=openvins image:=/my/cam/image

Parameter files are layered in this order: ``config/<dataset>.yaml`` (topics, camera and bag time of a
dataset's bags), ``config/frontends/<frontend>.yaml`` (topics, frames and extrinsic beside a VIO
front-end), ``params_file`` (yours), then the ``use_sim_time``, ``map_path`` and ``graph_path``
arguments when given. ``image``, ``camera_info`` and ``odometry`` remap the detector's inputs (the
topics those files name) to other topics.
Written against the plain ``launch`` / ``launch_ros`` API; test/packaging/test_launch_file.py loads it with
stand-ins of those modules (they are not wheels) and starts what it names.
"""

from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "loopgnn_ros"
DATASETS = ("td2", "nclt", "none")
FRONTENDS = ("none", "openvins", "vins_fusion", "orb_slam3")

#: name, default, description (and the choices of the first two)
ARGUMENTS = (
    ("dataset", "td2", "parameter file config/<dataset>.yaml of a dataset's bags (none: node defaults)"),
    ("frontend", "none", "parameter file config/frontends/<frontend>.yaml beside a VIO front-end"),
    ("params_file", "", "one more parameter file, applied after those two (your calibration, tuning)"),
    ("use_sim_time", "", "true | false for both nodes (empty: as the files say; true when bag is given)"),
    ("map_path", "", "detector map file (SQLite; empty: as the files say, in memory by default)"),
    ("graph_path", "", "pose graph file (SQLite; empty: as the files say, in memory by default)"),
    ("image", "", "remap the detector's image topic to this one (empty: keep the files' topic)"),
    ("camera_info", "", "remap the detector's camera_info topic to this one (empty: keep)"),
    ("odometry", "", "remap the detector's odometry topic to this one (empty: keep)"),
    ("bag", "", "replay this bag (ROS 1 .bag, ROS 2 folder, .mcap/.db3) with /clock (empty: no replay)"),
    ("bag_dataset", "", "replay --dataset: td2 | nclt | a dataset YAML (empty: detect from the topics)"),
    ("rate", "1.0", "replay speed factor"),
)

#: the detector inputs the remapping arguments move: argument -> parameter naming the topic
REMAPPED = (("image", "image_topic"), ("camera_info", "camera_info_topic"), ("odometry", "odometry_topic"))


def _section(path: str, node: str) -> dict:
    """Return the ``ros__parameters`` of ``node`` in a parameter file, flattened to dotted names."""
    with open(path, encoding="utf-8") as stream:
        data = yaml.safe_load(stream) or {}
    out: dict = {}

    def walk(mapping: dict, prefix: str) -> None:
        for key, value in mapping.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            else:
                out[f"{prefix}{key}"] = value

    walk(data.get(node, {}).get("ros__parameters", {}), "")
    return out


def _parameter_files(config: str, dataset: str, frontend: str, extra: str) -> list[str]:
    """Return the parameter files of a dataset, a front-end and the user, in the order they apply."""
    files = []
    if dataset != "none":
        files.append(os.path.join(config, f"{dataset}.yaml"))
    if frontend != "none":
        files.append(os.path.join(config, "frontends", f"{frontend}.yaml"))
    if extra:
        files.append(extra)
    return files


def _remappings(config: str, files: list[str], arg: object) -> list[tuple[str, str]]:
    """Return the detector's remappings: from the topics the files name to the arguments given."""
    values = _section(os.path.join(config, "detector.yaml"), "detector")
    for path in files:
        values.update(_section(path, "detector"))
    suffix = "/compressed" if values.get("image_transport") == "compressed" else ""
    rules = []
    for name, parameter in REMAPPED:
        target = arg(name)
        if target:
            extra = suffix if name == "image" else ""
            rules.append((f"{values[parameter]}{extra}", f"{target}{extra}"))
    return rules


def _nodes(context: object) -> list:
    """Return the nodes of the launch arguments' values (run at launch time)."""

    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)

    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    files = _parameter_files(config, arg("dataset"), arg("frontend"), arg("params_file"))
    common: dict = {}
    sim_time = arg("use_sim_time") or ("true" if arg("bag") else "")
    if sim_time:
        common["use_sim_time"] = sim_time.lower() == "true"
    detector = {**common, **({"map_path": arg("map_path")} if arg("map_path") else {})}
    graph = {**common, **({"map_path": arg("graph_path")} if arg("graph_path") else {})}
    nodes = [
        Node(
            package=PACKAGE,
            executable="detector",
            name="detector",
            output="screen",
            parameters=[*files, detector],
            remappings=_remappings(config, files, arg),
        ),
        Node(
            package=PACKAGE,
            executable="pose_graph",
            name="pose_graph",
            output="screen",
            parameters=[*files, graph],
        ),
    ]
    if arg("bag"):
        dataset = ["--dataset", arg("bag_dataset")] if arg("bag_dataset") else []
        nodes.append(
            Node(
                package=PACKAGE,
                executable="replay",
                output="screen",
                # the detector takes a few seconds to load its network: wait up to a minute for it
                arguments=[
                    arg("bag"),
                    "--rate",
                    arg("rate"),
                    *dataset,
                    "--wait-subscribers",
                    "60",
                    "--no-progress",
                ],
            )
        )
    return nodes


def generate_launch_description() -> LaunchDescription:
    """Return the launch description: the arguments, then the nodes they choose."""
    declared = []
    for name, default, description in ARGUMENTS:
        choices = {"dataset": DATASETS, "frontend": FRONTENDS}.get(name)
        extra = {"choices": list(choices)} if choices else {}
        declared.append(DeclareLaunchArgument(name, default_value=default, description=description, **extra))
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
