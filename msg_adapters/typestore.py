"""Register the ``loopgnn_interfaces`` message types in a rosbags typestore."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["LOOPGNN_MESSAGE_NAMES", "find_msg_dir", "loopgnn_msg_definitions", "register_loopgnn_types"]

LOOPGNN_MESSAGE_NAMES = ("Keyframe", "LoopClosure", "LoopClosureArray")
_PACKAGE = "loopgnn_interfaces"


def find_msg_dir() -> Path:
    """Return the folder with the ``loopgnn_interfaces`` ``.msg`` files.

    Looks in the source tree next to this package (editable installs), then in the ``share/`` folder of
    every prefix on ``AMENT_PREFIX_PATH`` and of ``sys.prefix`` (venv or colcon installs).

    Raises:
        FileNotFoundError: if no folder holds all the message files.
    """
    candidates = [Path(__file__).resolve().parents[1] / "interfaces" / _PACKAGE / "msg"]
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates += [Path(prefix) / "share" / _PACKAGE / "msg" for prefix in [*prefixes, sys.prefix]]
    for folder in candidates:
        if all((folder / f"{name}.msg").is_file() for name in LOOPGNN_MESSAGE_NAMES):
            return folder
    searched = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(
        f"loopgnn_interfaces .msg files not found (searched {searched}): run 'make setup'"
    )


def loopgnn_msg_definitions(msg_dir: Path | None = None) -> dict[str, str]:
    """Return ``{"loopgnn_interfaces/msg/Name": msg text}`` for every loopgnn message."""
    folder = find_msg_dir() if msg_dir is None else msg_dir
    return {
        f"{_PACKAGE}/msg/{name}": (folder / f"{name}.msg").read_text(encoding="utf-8")
        for name in LOOPGNN_MESSAGE_NAMES
    }


def register_loopgnn_types(typestore: Any, msg_dir: Path | None = None) -> Any:
    """Register the loopgnn_interfaces types in a rosbags ``typestore`` (idempotent); return it.

    The typestore must already know ``std_msgs``, ``geometry_msgs`` and ``builtin_interfaces`` (every
    ROS 2 store does, e.g. ``get_typestore(Stores.ROS2_JAZZY)``).
    """
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in loopgnn_msg_definitions(msg_dir).items():
        types.update(get_types_from_msg(text, name))
    missing = {name: value for name, value in types.items() if name not in typestore.fielddefs}
    if missing:
        typestore.register(missing)
    return typestore
