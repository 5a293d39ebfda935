"""Build output messages for rclpy or for a rosbags typestore through one interface.

Input conversions only read attributes, so they accept rclpy messages and rosbags dataclasses alike.
Output conversions need concrete classes: they take a :class:`MessageFactory`, which is
:class:`RclpyFactory` (the default) or a :class:`TypestoreFactory` wrapping a rosbags typestore.
"""

from __future__ import annotations

import array
import importlib
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

__all__ = [
    "MessageFactory",
    "RclpyFactory",
    "TypestoreFactory",
    "resolve_factory",
]


class MessageFactory(Protocol):
    """Make messages of one middleware binding from their ROS 2 type names."""

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Return a message of type ``msgtype`` (e.g. ``"sensor_msgs/msg/Image"``) with ``fields``."""
        ...

    def byte_sequence(self, data: npt.NDArray[np.uint8]) -> Any:
        """Return ``data`` in the form this binding stores a ``uint8[]`` field in."""
        ...

    def float_sequence(self, data: npt.ArrayLike) -> Any:
        """Return ``data`` in the form this binding stores a ``float64[]`` field in."""
        ...


class RclpyFactory:
    """Make rclpy message objects (the generated Python classes, imported on first use)."""

    def __init__(self) -> None:
        self._classes: dict[str, type] = {}

    def message_class(self, msgtype: str) -> type:
        """Return the rclpy class of ``msgtype`` (``pkg/msg/Name``)."""
        cls = self._classes.get(msgtype)
        if cls is None:
            package, kind, name = _split_type(msgtype)
            try:
                module = importlib.import_module(f"{package}.{kind}")
            except ImportError as exc:
                raise ImportError(
                    f"cannot import {package}.{kind} for {msgtype}: is the package built and installed "
                    "(for loopgnn_interfaces: run 'make setup')?"
                ) from exc
            cls = getattr(module, name)
            self._classes[msgtype] = cls
        return cls

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Return an rclpy message of type ``msgtype`` with ``fields``."""
        return self.message_class(msgtype)(**fields)

    def byte_sequence(self, data: npt.NDArray[np.uint8]) -> bytes:
        """Return ``data`` as bytes (rclpy stores ``uint8[]`` as ``array.array('B')``)."""
        return np.ascontiguousarray(data, dtype=np.uint8).tobytes()

    def float_sequence(self, data: npt.ArrayLike) -> array.array[float]:
        """Return ``data`` as ``array.array('d')`` (how rclpy stores ``float64[]``; it refuses numpy)."""
        return array.array("d", np.asarray(data, dtype=np.float64).reshape(-1).tolist())


class TypestoreFactory:
    """Make rosbags dataclass messages from a typestore (e.g. ``get_typestore(Stores.ROS2_JAZZY)``)."""

    def __init__(self, typestore: Any) -> None:
        self.typestore = typestore

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Return a rosbags dataclass of type ``msgtype`` with ``fields``."""
        try:
            cls = self.typestore.types[msgtype]
        except KeyError:
            hint = " (call msg_adapters.register_loopgnn_types first)" if "loopgnn" in msgtype else ""
            raise KeyError(f"type {msgtype} is not in the typestore{hint}") from None
        return cls(**fields)

    def byte_sequence(self, data: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Return ``data`` as a flat uint8 array (rosbags stores ``uint8[]`` as numpy arrays)."""
        return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1).copy()

    def float_sequence(self, data: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Return ``data`` as a flat float64 array (rosbags stores ``float64[]`` as numpy arrays)."""
        return np.array(data, dtype=np.float64).reshape(-1)


_DEFAULT = RclpyFactory()


def resolve_factory(factory: MessageFactory | None) -> MessageFactory:
    """Return ``factory``, or the shared :class:`RclpyFactory` when it is None."""
    return _DEFAULT if factory is None else factory


def _split_type(msgtype: str) -> tuple[str, str, str]:
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"invalid message type {msgtype!r}: expected 'package/msg/Name'")
    return parts[0], parts[1], parts[2]
