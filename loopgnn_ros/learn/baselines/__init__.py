"""Evaluated methods (the rows of Table I) behind one registry.

``create_method(name)`` builds a :class:`~loopgnn_ros.learn.baselines.base.Method`. Rows to come
(``calc``, ``loopcnn``: a global CNN descriptor per keyframe scored by cosine over the same
candidates) implement ``Method`` and call :func:`register_method`.
"""

from __future__ import annotations

from collections.abc import Callable

from loopgnn_ros.learn.baselines.base import Method, MethodUnavailableError

__all__ = ["METHOD_NAMES", "Method", "MethodUnavailableError", "create_method", "register_method"]

_FACTORIES: dict[str, Callable[[], Method]] = {}


def _builtin() -> dict[str, Callable[[], Method]]:
    from loopgnn_ros.learn.baselines.bow import BowMethod
    from loopgnn_ros.learn.baselines.gnn import GnnMethod, GnnRansacMethod
    from loopgnn_ros.learn.baselines.vlad import VladMethod
    from loopgnn_ros.learn.baselines.xfeat_ransac import XFeatRansacMethod

    return {
        "vlad": VladMethod,
        "bow": BowMethod,
        "xfeat-ransac": XFeatRansacMethod,
        "pair-netvlad": lambda: GnnMethod("pair-netvlad"),
        "loopgnn": lambda: GnnMethod("loopgnn"),
        "loopgnn-ransac": GnnRansacMethod,
    }


#: the built-in rows in Table I order (VPR, LCD, GV)
METHOD_NAMES: tuple[str, ...] = ("bow", "vlad", "pair-netvlad", "loopgnn", "xfeat-ransac", "loopgnn-ransac")


def register_method(name: str, factory: Callable[[], Method]) -> None:
    """Make ``name`` available to :func:`create_method` (e.g. ``calc``, ``loopcnn``)."""
    _FACTORIES[name] = factory


def create_method(name: str) -> Method:
    """Build the method called ``name``.

    Raises:
        ValueError: if no such method is registered.
    """
    factories = {**_builtin(), **_FACTORIES}
    if name not in factories:
        raise ValueError(f"unknown method {name!r}: choose from {', '.join(sorted(factories))}")
    return factories[name]()
