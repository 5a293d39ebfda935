"""Describe each field of a config dataclass once, beside the field: what it does and what it allows.

A field declared with :func:`setting` carries a :class:`Setting` (description, numeric range, choices)
in its ``dataclasses.field`` metadata. :func:`validate`, called from the dataclass's ``__post_init__``,
checks an instance against it, and :func:`collect_settings` lists the settings of every (nested) field
under its dotted name, which is all a front-end (ROS parameters, YAML files, argparse) needs::

    @dataclass(frozen=True)
    class Config:
        depth: int = setting(2, "loops guiding verification", low=0, high=100)

        def __post_init__(self) -> None:
            validate(self)

ROS-free on purpose: the node side (``loopgnn_ros.nodes.params``) maps these onto parameter descriptors.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["Setting", "collect_settings", "setting", "setting_metadata", "setting_of", "validate"]

T = TypeVar("T")

#: key of the :class:`Setting` in a field's metadata
METADATA_KEY = "loopgnn_setting"


@dataclass(frozen=True)
class Setting:
    """Description and allowed values of one config field.

    Attributes:
        description: what the field does (``ros2 param describe``, YAML comments, ``--help``).
        low, high: numeric bounds (None = unbounded on that side; ``math.inf`` is allowed).
        low_open, high_open: the bound itself is excluded (``(0, 1)`` rather than ``[0, 1]``).
        choices: the allowed string values (empty = any).
    """

    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    low_open: bool = False
    high_open: bool = False

    @property
    def bounded(self) -> bool:
        """Whether the setting has a numeric bound."""
        return self.low is not None or self.high is not None

    def range_text(self) -> str:
        """Return the allowed range in interval notation, e.g. ``[16, 16384]`` or ``(0, inf)``."""
        low = "-inf" if self.low is None else _number(self.low)
        high = "inf" if self.high is None else _number(self.high)
        opening = "(" if self.low_open or self.low is None else "["
        closing = ")" if self.high_open or self.high is None else "]"
        return f"{opening}{low}, {high}{closing}"

    def allows(self, value: Any) -> bool:
        """Return True if ``value`` is one of the choices and within the range (NaN never is)."""
        if self.choices and value not in self.choices:
            return False
        if not self.bounded or isinstance(value, str):
            return True
        values = list(value) if isinstance(value, (tuple, list)) else [value]
        return all(self._in_range(float(v)) for v in values)

    def _in_range(self, v: float) -> bool:
        if math.isnan(v):
            return False
        if self.low is not None and (v <= self.low if self.low_open else v < self.low):
            return False
        return self.high is None or not (v >= self.high if self.high_open else v > self.high)

    def check(self, name: str, value: Any) -> None:
        """Check ``value`` of the field (or parameter) ``name``.

        Raises:
            ValueError: ``<name>=<value> is not one of ...`` or ``<name>=<value> is out of range [...]``
                (None, the value of an unset optional field, passes).
        """
        if value is None:  # an optional field left unset
            return
        if self.choices and value not in self.choices:
            raise ValueError(f"{name}={value!r} is not one of {', '.join(self.choices)}")
        if not self.allows(value):
            raise ValueError(f"{name}={value!r} is out of range {self.range_text()}")


def _number(value: float) -> str:
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e6 else f"{value:g}"


def setting_metadata(
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: Iterable[str] = (),
    low_open: bool = False,
    high_open: bool = False,
) -> dict[str, Setting]:
    """Return field metadata holding a :class:`Setting`, for ``field(metadata=...)`` of a required field."""
    return {METADATA_KEY: Setting(description, low, high, tuple(choices), low_open, high_open)}


def setting(
    default: T,
    description: str,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: Iterable[str] = (),
    low_open: bool = False,
    high_open: bool = False,
) -> T:
    """Return a dataclass field with ``default`` whose metadata describes it (see :class:`Setting`).

    Typed as the default so that ``max_keypoints: int = setting(2048, ...)`` type-checks like a plain
    default.

    Raises:
        ValueError: if the default itself is not allowed (caught when the class is defined).
    """
    metadata = setting_metadata(
        description, low=low, high=high, choices=choices, low_open=low_open, high_open=high_open
    )
    if not isinstance(default, bool) and isinstance(default, (int, float, str, tuple)):
        metadata[METADATA_KEY].check("default", default)
    return dataclasses.field(default=default, metadata=metadata)


def setting_of(f: dataclasses.Field[Any]) -> Setting | None:
    """Return the :class:`Setting` of a dataclass field, or None if it was declared without one."""
    spec = f.metadata.get(METADATA_KEY)
    return spec if isinstance(spec, Setting) else None


def validate(config: object) -> None:
    """Check every field of a dataclass instance that has a :class:`Setting` (nested ones check themselves).

    Raises:
        ValueError: naming the first field whose value is not allowed, and what is allowed.
    """
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        spec = setting_of(f)
        if spec is not None:
            spec.check(f.name, getattr(config, f.name))


def collect_settings(cls: type, prefix: str = "") -> dict[str, Setting]:
    """Return ``{dotted name: Setting}`` of every leaf field of a (nested) config dataclass.

    Args:
        cls: the dataclass; a field whose type is a dataclass adds its fields as ``<field>.<name>``.
        prefix: prepended to every name.

    Raises:
        TypeError: if ``cls`` is not a dataclass.
        KeyError: if a leaf field has no setting in its metadata.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"expected a dataclass, got {cls!r}")
    hints = typing.get_type_hints(cls)
    out: dict[str, Setting] = {}
    for f in dataclasses.fields(cls):
        name = f"{prefix}{f.name}"
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            out.update(collect_settings(kind, f"{name}."))
            continue
        spec = setting_of(f)
        if spec is None:
            raise KeyError(f"config field {name} ({cls.__name__}.{f.name}) has no description and range")
        out[name] = spec
    return out
