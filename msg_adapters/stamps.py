"""Convert ``builtin_interfaces/Time`` stamps and headers to integer nanoseconds and back."""

from __future__ import annotations

import struct
from typing import Any

from msg_adapters.errors import MessageConversionError
from msg_adapters.factory import MessageFactory, resolve_factory

__all__ = ["header_stamp_ns", "make_header", "ns_to_stamp", "restamp_cdr_header", "stamp_to_ns"]

_NS = 1_000_000_000
_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1


def stamp_to_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as integer nanoseconds.

    Raises:
        MessageConversionError: if ``nanosec`` is outside ``[0, 1e9)``.
    """
    sec = int(stamp.sec)
    nanosec = int(stamp.nanosec)
    if not 0 <= nanosec < _NS:
        raise MessageConversionError(f"invalid stamp: nanosec={nanosec} must be in [0, 1e9)")
    return sec * _NS + nanosec


def ns_to_stamp(stamp_ns: int, factory: MessageFactory | None = None) -> Any:
    """Return a ``builtin_interfaces/Time`` for integer nanoseconds (negative times floor to ``sec``).

    Raises:
        MessageConversionError: if the seconds do not fit the message's int32 ``sec`` field.
    """
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise MessageConversionError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)")
    return resolve_factory(factory).make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)


def header_stamp_ns(msg: Any) -> int:
    """Return the header stamp of a message with a ``std_msgs/Header`` as integer nanoseconds."""
    return stamp_to_ns(msg.header.stamp)


def make_header(stamp_ns: int, frame_id: str, factory: MessageFactory | None = None) -> Any:
    """Return a ``std_msgs/Header`` with the stamp ``stamp_ns`` and ``frame_id``."""
    factory = resolve_factory(factory)
    return factory.make("std_msgs/msg/Header", stamp=ns_to_stamp(stamp_ns, factory), frame_id=str(frame_id))


_CDR_ORDER = {b"\x00\x00": ">", b"\x00\x01": "<"}


def restamp_cdr_header(data: bytes, stamp_ns: int, *, only_if_zero: bool = True) -> bytes:
    """Return a CDR message whose first field is a ``std_msgs/Header``, with the header stamp set.

    The stamp sits right after the 4-byte encapsulation header (``int32 sec``, ``uint32 nanosec``).
    With ``only_if_zero`` a message that has a stamp already is returned unchanged.

    Raises:
        MessageConversionError: if ``data`` is not plain CDR.
    """
    order = _CDR_ORDER.get(bytes(data[:2]))
    if order is None or len(data) < 12:
        raise MessageConversionError("not a plain CDR message (unknown encapsulation or too short)")
    if only_if_zero and any(data[4:12]):
        return bytes(data)
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise MessageConversionError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)")
    return bytes(data[:4]) + struct.pack(f"{order}iI", sec, nanosec) + bytes(data[12:])
