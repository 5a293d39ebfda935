"""Mirror frozen config dataclasses one-to-one as ROS 2 parameters (and ROS parameter YAML files).

A nested dataclass field becomes a dotted prefix: ``DetectorConfig.retrieval.exclude_recent`` is
the parameter ``retrieval.exclude_recent``, and nests the same way in a ``ros__parameters`` YAML file.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = [
    "ParamSpec",
    "check_value",
    "declare_parameters",
    "flatten",
    "load_parameter_file",
    "read_parameters",
    "to_parameter_yaml",
    "unflatten",
]

C = TypeVar("C")

_SCALARS = (bool, int, float, str)


@dataclass(frozen=True)
class ParamSpec:
    """Description and allowed values of one parameter.

    Attributes:
        description: what the parameter does (shown by ``ros2 param describe``).
        low, high: inclusive numeric range (both or neither).
        choices: allowed string values.
    """

    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def flatten(config: object, prefix: str = "") -> dict[str, bool | int | float | str]:
    """Return ``{dotted name: value}`` of a (nested) dataclass instance.

    Raises:
        TypeError: if a field is neither a scalar (bool, int, float, str) nor a dataclass.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"expected a dataclass instance, got {type(config).__name__}")
    out: dict[str, bool | int | float | str] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(flatten(value, prefix=f"{name}."))
        elif isinstance(value, _SCALARS):
            out[name] = value
        else:
            raise TypeError(f"config field {name} has unsupported type {type(value).__name__}")
    return out


def _coerce(name: str, kind: Any, value: Any) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"parameter {name} must be a bool, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"parameter {name} must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"parameter {name} must be a number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"parameter {name} must be a string, got {value!r}")
        return value
    raise TypeError(f"config field {name} has unsupported type {kind}")


def unflatten(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    """Build a ``cls`` instance from dotted values; missing names keep the dataclass default.

    Raises:
        ValueError: if a value has the wrong type.
    """
    kwargs: dict[str, Any] = {}
    types = _field_types(cls)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        name = f"{prefix}{f.name}"
        kind = types[f.name]
        if dataclasses.is_dataclass(kind):
            kwargs[f.name] = unflatten(kind, values, prefix=f"{name}.")  # type: ignore[arg-type]
        elif name in values:
            kwargs[f.name] = _coerce(name, kind, values[name])
    return cls(**kwargs)


def check_value(name: str, value: Any, spec: ParamSpec | None) -> None:
    """Check a value against its spec.

    Raises:
        ValueError: if the value is out of range or not one of the choices.
    """
    if spec is None:
        return
    if spec.choices and value not in spec.choices:
        raise ValueError(f"parameter {name}={value!r} must be one of {', '.join(spec.choices)}")
    if spec.low is not None and spec.high is not None and not spec.low <= value <= spec.high:
        raise ValueError(f"parameter {name}={value!r} must be in [{spec.low}, {spec.high}]")


def declare_parameters(node: Any, configs: Sequence[object], specs: Mapping[str, ParamSpec]) -> None:
    """Declare every field of the given config dataclass instances as a ROS parameter of ``node``.

    Raises:
        ValueError: if two configs share a parameter name or a field has no spec.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    seen: set[str] = set()
    for config in configs:
        for name, default in flatten(config).items():
            if name in seen:
                raise ValueError(f"parameter {name} is declared by two configs")
            seen.add(name)
            spec = specs.get(name)
            if spec is None:
                raise ValueError(f"parameter {name} has no description: add it to the node's specs")
            descriptor = ParameterDescriptor(description=spec.description)
            if spec.choices:
                descriptor.additional_constraints = f"one of: {', '.join(spec.choices)}"
            if spec.low is not None and spec.high is not None:
                if isinstance(default, float):
                    descriptor.floating_point_range = [
                        FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
                    ]
                elif isinstance(default, int) and not isinstance(default, bool):
                    descriptor.integer_range = [
                        IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)
                    ]
            node.declare_parameter(name, default, descriptor)


def read_parameters(node: Any, cls: type[C], specs: Mapping[str, ParamSpec]) -> C:
    """Return a ``cls`` instance from ``node``'s current parameter values.

    Raises:
        ValueError: if a value has the wrong type, is out of range or not one of its choices.
    """
    names = flatten(cls())
    values = {name: node.get_parameter(name).value for name in names}
    for name, value in values.items():
        check_value(name, value, specs.get(name))
    return unflatten(cls, values)


def _flatten_mapping(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten_mapping(value, prefix=f"{name}."))
        else:
            out[name] = value
    return out


def load_parameter_file(path: Path, node_name: str) -> dict[str, Any]:
    """Return the dotted parameters of ``node_name`` in a ROS 2 parameter YAML file.

    Raises:
        ValueError: if the file has no ``<node_name>: ros__parameters:`` section.
    """
    with Path(path).open(encoding="utf-8") as stream:
        data = yaml.safe_load(stream)
    try:
        section = data[node_name]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path} has no '{node_name}: ros__parameters:' section") from exc
    return _flatten_mapping(section)


def _yaml_scalar(value: bool | int | float | str) -> str:
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return text.removesuffix("\n...").strip()


def to_parameter_yaml(
    node_name: str, configs: Sequence[object], specs: Mapping[str, ParamSpec], header: str = ""
) -> str:
    """Return a ROS 2 parameter file of the configs' values, each commented with its spec."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines += [f"{node_name}:", "  ros__parameters:"]
    opened: list[str] = []
    for config in configs:
        for name, value in flatten(config).items():
            *groups, leaf = name.split(".")
            common = 0
            while common < min(len(groups), len(opened)) and groups[common] == opened[common]:
                common += 1
            opened = opened[:common]
            for group in groups[common:]:
                lines.append(f"{'  ' * (2 + len(opened))}{group}:")
                opened.append(group)
            spec = specs.get(name)
            note = spec.description if spec else ""
            if spec and spec.choices:
                note += f" ({' | '.join(spec.choices)})"
            elif spec and spec.low is not None and spec.high is not None:
                note += f" [{spec.low:g}, {spec.high:g}]"
            indent = "  " * (2 + len(opened))
            lines.append(f"{indent}{leaf}: {_yaml_scalar(value)}" + (f"  # {note}" if note else ""))
    return "\n".join(lines) + "\n"
