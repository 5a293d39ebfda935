"""Errors raised by the message adapters."""

from __future__ import annotations

__all__ = ["MessageConversionError"]


class MessageConversionError(ValueError):
    """A message cannot be converted: unsupported encoding, malformed or non-finite content."""
