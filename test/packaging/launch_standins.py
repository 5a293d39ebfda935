"""Load a launch file with stand-ins of ``launch`` and ``launch_ros`` (no wheels exist for them).

The stand-ins record what the file builds: :class:`LaunchDescription` entities, declared arguments, and
:class:`Node` actions with their package, executable, parameters, remappings and arguments.
:func:`evaluate` runs the file's ``OpaqueFunction`` s on argument values as ``ros2 launch`` would, and
:func:`command_line` turns a node into the command ``launch_ros`` runs (executable from the ament index,
``--ros-args``, ``-r __node:=``, ``--params-file`` for files, ``-p`` for inline parameters, ``-r`` rules).
Only the API the file uses is modelled; anything else fails loudly (AttributeError on import).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import types
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class LaunchDescription:
    """Stand-in of ``launch.LaunchDescription``."""

    entities: list[Any]


@dataclass
class DeclareLaunchArgument:
    """Stand-in of ``launch.actions.DeclareLaunchArgument``."""

    name: str
    default_value: str | None = None
    description: str = ""
    choices: list[str] | None = None


@dataclass
class OpaqueFunction:
    """Stand-in of ``launch.actions.OpaqueFunction``."""

    function: Any


@dataclass(frozen=True)
class LaunchConfiguration:
    """Stand-in of ``launch.substitutions.LaunchConfiguration``."""

    variable_name: str

    def perform(self, context: Context) -> str:
        """Return the argument's value in ``context``."""
        return context.launch_configurations[self.variable_name]


@dataclass
class Node:
    """Stand-in of ``launch_ros.actions.Node``."""

    package: str
    executable: str
    name: str | None = None
    output: str | None = None
    parameters: list[Any] = field(default_factory=list)
    remappings: list[tuple[str, str]] = field(default_factory=list)
    arguments: list[str] = field(default_factory=list)


@dataclass
class Context:
    """Stand-in of ``launch.LaunchContext``: the arguments' values."""

    launch_configurations: dict[str, str]


def _modules() -> dict[str, types.ModuleType]:
    launch = types.ModuleType("launch")
    actions = types.ModuleType("launch.actions")
    substitutions = types.ModuleType("launch.substitutions")
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    launch.LaunchDescription = LaunchDescription  # type: ignore[attr-defined]
    launch.actions = actions  # type: ignore[attr-defined]
    launch.substitutions = substitutions  # type: ignore[attr-defined]
    actions.DeclareLaunchArgument = DeclareLaunchArgument  # type: ignore[attr-defined]
    actions.OpaqueFunction = OpaqueFunction  # type: ignore[attr-defined]
    substitutions.LaunchConfiguration = LaunchConfiguration  # type: ignore[attr-defined]
    launch_ros.actions = ros_actions  # type: ignore[attr-defined]
    ros_actions.Node = Node  # type: ignore[attr-defined]
    return {
        "launch": launch,
        "launch.actions": actions,
        "launch.substitutions": substitutions,
        "launch_ros": launch_ros,
        "launch_ros.actions": ros_actions,
    }


@contextmanager
def ament_prefix(path: str) -> Iterator[None]:
    """Set ``AMENT_PREFIX_PATH`` for the block (the ament index of a sourced workspace)."""
    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = path
    try:
        yield
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved


def load(path: Path) -> LaunchDescription:
    """Import the launch file with the stand-ins in ``sys.modules``; return its launch description."""
    saved = {name: sys.modules.get(name) for name in _modules()}
    sys.modules.update(_modules())
    try:
        spec = importlib.util.spec_from_file_location(f"launch_file_{path.stem.replace('.', '_')}", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.generate_launch_description()
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def arguments(description: LaunchDescription) -> dict[str, DeclareLaunchArgument]:
    """Return the declared arguments by name."""
    return {e.name: e for e in description.entities if isinstance(e, DeclareLaunchArgument)}


def evaluate(description: LaunchDescription, given: Mapping[str, str]) -> list[Node]:
    """Return the nodes the description starts with the arguments ``given`` (defaults for the rest).

    Raises:
        ValueError: for an undeclared argument, or a value outside an argument's choices.
    """
    declared = arguments(description)
    unknown = set(given) - set(declared)
    if unknown:
        raise ValueError(f"undeclared launch arguments {sorted(unknown)}")
    values = {name: arg.default_value or "" for name, arg in declared.items()}
    values.update(given)
    for name, arg in declared.items():
        if arg.choices is not None and values[name] not in arg.choices:
            raise ValueError(f"{name}:={values[name]} is not one of {arg.choices}")
    context = Context(values)
    nodes: list[Node] = []
    for entity in description.entities:
        if isinstance(entity, Node):
            nodes.append(entity)
        elif isinstance(entity, OpaqueFunction):
            nodes.extend(a for a in entity.function(context) if isinstance(a, Node))
    return nodes


def _param_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value) if value == "" or value.lower() in ("true", "false") else value
    return json.dumps(value)


def command_line(node: Node) -> list[str]:
    """Return the command ``launch_ros`` would run for ``node`` (AMENT_PREFIX_PATH must be set)."""
    from ament_index_python.packages import get_package_prefix

    executable = Path(get_package_prefix(node.package)) / "lib" / node.package / node.executable
    argv = [str(executable), *node.arguments, "--ros-args"]
    if node.name:
        argv += ["-r", f"__node:={node.name}"]
    for entry in node.parameters:
        if isinstance(entry, str):
            argv += ["--params-file", entry]
        else:
            for name, value in entry.items():
                argv += ["-p", f"{name}:={_param_text(value)}"]
    for source, target in node.remappings:
        argv += ["-r", f"{source}:={target}"]
    return argv
