"""Errors of the pose graph: inputs that cannot enter it and files that cannot back it."""

from __future__ import annotations

__all__ = ["InvalidInputError", "PoseGraphStoreError"]


class InvalidInputError(ValueError):
    """Raised for a keyframe or loop closure that cannot enter the graph (NaN, not rigid, out of order)."""


class PoseGraphStoreError(RuntimeError):
    """Raised when a pose-graph file cannot be opened or read."""
