"""Mirror frozen config dataclasses one-to-one as ROS 2 parameters.

A nested dataclass field becomes a dotted prefix: ``DetectorConfig.retrieval.exclude_recent`` is the
parameter ``retrieval.exclude_recent``. The description, range and choices of every parameter come from
the fields' :class:`~loopgnn_ros.core.settings.Setting` metadata; a bad value, whether rclpy's descriptor
or the setting refuses it, is reported as one ``ValueError``:
``parameter max_keypoints=-5 is out of range [16, 16384]``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, TypeVar

from loopgnn_ros.core.settings import Setting, collect_settings

__all__ = [
    "ParamValue",
    "check_parameter",
    "coerce",
    "declare_parameters",
    "flatten",
    "parameter_settings",
    "read_parameters",
    "reject_unknown_parameters",
    "unflatten",
]

C = TypeVar("C")

#: a parameter value: a scalar, or a list of floats for a ``tuple[float, ...]`` field
ParamValue = bool | int | float | str | list[float]

_SCALARS = (bool, int, float, str)
_INT64 = 2**63 - 1


def _leaves(cls: type, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Yield ``(dotted name, type)`` of every leaf field of a (nested) dataclass."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        name = f"{prefix}{f.name}"
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            yield from _leaves(kind, f"{name}.")
        else:
            yield name, kind


def _is_float_tuple(kind: Any) -> bool:
    return typing.get_origin(kind) is tuple and typing.get_args(kind) == (float, Ellipsis)


def flatten(config: object, prefix: str = "") -> dict[str, ParamValue]:
    """Return ``{dotted name: value}`` of a (nested) dataclass instance (tuples become lists).

    Raises:
        TypeError: if a field is neither a scalar (bool, int, float, str), a tuple of floats nor a
            dataclass.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"expected a dataclass instance, got {type(config).__name__}")
    out: dict[str, ParamValue] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(flatten(value, prefix=f"{name}."))
        elif isinstance(value, _SCALARS):
            out[name] = value
        elif isinstance(value, tuple) and all(isinstance(v, float) for v in value):
            out[name] = list(value)
        else:
            raise TypeError(f"config field {name} has unsupported type {type(value).__name__}")
    return out


def coerce(name: str, kind: Any, value: Any) -> Any:
    """Return a parameter value as the field type ``kind`` wants it (an int is a valid float).

    Raises:
        ValueError: ``parameter <name> must be a(n) <type>, got <value>``.
    """
    if _is_float_tuple(kind):
        if (
            isinstance(value, str)
            or not isinstance(value, Sequence)
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
        ):
            raise ValueError(f"parameter {name} must be a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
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


def check_parameter(name: str, kind: Any, value: Any, spec: Setting | None) -> Any:
    """Return ``value`` coerced to ``kind`` after checking it against its setting.

    Raises:
        ValueError: ``parameter <name>=<value> is out of range [...]`` (or not one of the choices, or
            of the wrong type).
    """
    value = coerce(name, kind, value)
    if spec is not None:
        spec.check(f"parameter {name}", value)
    return value


def unflatten(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    """Build a ``cls`` instance from dotted values; missing names keep the dataclass default.

    Raises:
        ValueError: if a value has the wrong type (or the dataclass refuses it).
    """
    kwargs: dict[str, Any] = {}
    types = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        name = f"{prefix}{f.name}"
        kind = types[f.name]
        if dataclasses.is_dataclass(kind):
            kwargs[f.name] = unflatten(kind, values, prefix=f"{name}.")  # type: ignore[arg-type]
        elif name in values:
            kwargs[f.name] = coerce(name, kind, values[name])
    return cls(**kwargs)


def parameter_settings(classes: Sequence[type]) -> dict[str, Setting]:
    """Return the settings of every parameter the config classes declare, by dotted name.

    Args:
        classes: the node's config dataclasses, declared side by side.

    Raises:
        ValueError: if two classes declare the same parameter.
        KeyError: if a field has no setting.
    """
    out: dict[str, Setting] = {}
    for cls in classes:
        for name, spec in collect_settings(cls).items():
            if name in out:
                raise ValueError(f"parameter {name} is declared by two configs")
            out[name] = spec
    return out


def _descriptor(spec: Setting, value: ParamValue, dynamic: bool = False) -> Any:
    """Return the ``ParameterDescriptor`` of a setting (with its range when both ends are finite)."""
    import math

    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    descriptor = ParameterDescriptor(description=spec.description, dynamic_typing=dynamic)
    if spec.choices:
        descriptor.additional_constraints = f"one of: {', '.join(spec.choices)}"
    elif spec.bounded:
        descriptor.additional_constraints = f"in {spec.range_text()}"
    low, high = spec.low, spec.high
    if dynamic or low is None or high is None or not (math.isfinite(low) and math.isfinite(high)):
        return descriptor
    if isinstance(value, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif isinstance(value, int) and not isinstance(value, bool):
        first = math.ceil(low) + (1 if spec.low_open and float(low).is_integer() else 0)
        last = math.floor(high) - (1 if spec.high_open and float(high).is_integer() else 0)
        descriptor.integer_range = [
            IntegerRange(from_value=max(first, -_INT64), to_value=min(last, _INT64), step=1)
        ]
    return descriptor


def _declare(node: Any, name: str, kind: Any, default: ParamValue, spec: Setting) -> None:
    """Declare one parameter; a value rclpy refuses is reported like every other bad value."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    try:
        node.declare_parameter(name, default, _descriptor(spec, default))
    except (InvalidParameterTypeException, InvalidParameterValueException):
        # read the refused value back without checks, then raise the common error (or, for an
        # integer given for a float, declare the converted value)
        given = node.declare_parameter(name, default, _descriptor(spec, default, dynamic=True)).value
        node.undeclare_parameter(name)
        value = check_parameter(name, kind, given, spec)
        ros_value = list(value) if isinstance(value, tuple) else value
        node.declare_parameter(name, ros_value, _descriptor(spec, ros_value), ignore_override=True)


def declare_parameters(node: Any, configs: Sequence[object], settings: Mapping[str, Setting]) -> None:
    """Declare every field of the given config dataclass instances as a ROS parameter of ``node``.

    Raises:
        ValueError: if a given value is of the wrong type, out of range or not one of the choices; if
            two configs share a parameter name or a field has no setting.
    """
    seen: set[str] = set()
    for config in configs:
        defaults = flatten(config)
        for name, kind in _leaves(type(config)):
            if name in seen:
                raise ValueError(f"parameter {name} is declared by two configs")
            seen.add(name)
            spec = settings.get(name)
            if spec is None:
                raise ValueError(f"parameter {name} has no description: give its field a setting()")
            _declare(node, name, kind, defaults[name], spec)


#: parameters every rclpy node declares itself (or may, for QoS overrides)
_RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def reject_unknown_parameters(node: Any) -> None:
    """Refuse parameters given on the command line or in a file that the node does not declare.

    rclpy keeps such overrides silently (``allow_undeclared_parameters=False`` only refuses
    ``set_parameters`` calls); a typo would then leave the default in place without a word.

    Raises:
        ValueError: ``unknown parameter(s) <names> (see `<node> --help`)``.
    """
    declared = set(node._parameters) | set(_RCLPY_PARAMETERS)
    given = set(node._parameter_overrides)
    unknown = sorted(n for n in given - declared if not n.startswith("qos_overrides."))
    if unknown:
        plural = "s" if len(unknown) > 1 else ""
        raise ValueError(
            f"unknown parameter{plural} {', '.join(unknown)} of node {node.get_name()} "
            f"(see `{node.get_name()} --help` for the parameters)"
        )


def read_parameters(node: Any, cls: type[C], settings: Mapping[str, Setting]) -> C:
    """Return a ``cls`` instance from ``node``'s current parameter values.

    Raises:
        ValueError: if a value has the wrong type, is out of range or not one of its choices.
    """
    values = {
        name: check_parameter(name, kind, node.get_parameter(name).value, settings.get(name))
        for name, kind in _leaves(cls)
    }
    return unflatten(cls, values)
