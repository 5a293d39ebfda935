"""``--help`` of the node scripts: their parameters (from the config dataclasses), topics and services."""

from __future__ import annotations

import dataclasses
import textwrap
from collections.abc import Mapping, Sequence

from loopgnn_ros.core.settings import Setting
from loopgnn_ros.nodes.params import flatten

__all__ = ["node_help"]

_WIDTH = 110


def _range(spec: Setting) -> str:
    if spec.choices:
        return " | ".join(spec.choices)
    return spec.range_text() if spec.bounded else ""


def node_help(
    prog: str,
    summary: str,
    configs: Sequence[object],
    settings: Mapping[str, Setting],
    interfaces: Sequence[str],
) -> str:
    """Return the ``--help`` text of a node script.

    Args:
        prog: the script's name.
        summary: what the node does (a paragraph).
        configs: the node's config dataclass instances at their defaults, declared in this order.
        settings: the setting of every parameter, by dotted name.
        interfaces: one line per topic or service (``subscribes <topic> (<type>)`` ...).
    """
    lines = [
        f"usage: {prog} [-h] [--version] [--debug] "
        "[--ros-args [-p NAME:=VALUE ...] [--params-file FILE ...]]",
        "",
        *textwrap.wrap(summary, _WIDTH),
        "",
        "options:",
        "  -h, --help     show this help (parameters, topics, services) and exit",
        "  --version      print the version and exit",
        "  --debug        show the traceback of an error",
        "",
        "topics and services:",
        *(f"  {line}" for line in interfaces),
        "",
        "parameters (NAME = default  [range | choices]: description); shipped files in config/:",
    ]
    for config in configs:
        assert dataclasses.is_dataclass(config)
        for name, value in flatten(config).items():
            spec = settings[name]
            shown = "''" if value == "" else str(value).lower() if isinstance(value, bool) else str(value)
            limits = _range(spec)
            lines.append(f"  {name} = {shown}" + (f"  {limits}" if limits else ""))
            lines += textwrap.wrap(
                spec.description, _WIDTH, initial_indent="      ", subsequent_indent="      "
            )
    lines += ["  use_sim_time = false", "      use the /clock topic's time (a replayed bag's)"]
    return "\n".join(lines) + "\n"
