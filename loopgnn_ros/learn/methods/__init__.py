"""Evaluated methods (the rows of Table I, LoopGNN included) behind one registry.

``create_method(name)`` builds a :class:`~loopgnn_ros.learn.methods.protocol.Method`; further rows
implement ``Method`` and call :func:`register_method`. Modules: ``protocol`` (the ``Method`` protocol),
``sequence_data`` (the per-sequence context), ``settings`` (``EvalSettings``), ``scores``
(``PairScores``), ``runners`` (shared scoring loops) and one module per row family (``whole_image``:
``calc`` and ``loopcnn``, one CNN descriptor per keyframe).
"""

from __future__ import annotations

from collections.abc import Callable

from loopgnn_ros.learn.methods.protocol import Method
from loopgnn_ros.learn.methods.scores import PairScores, Verified
from loopgnn_ros.learn.methods.sequence_data import MethodUnavailableError, SequenceData, SequenceLike
from loopgnn_ros.learn.methods.settings import PROTOCOLS, EvalSettings

__all__ = [
    "METHOD_NAMES",
    "PROTOCOLS",
    "EvalSettings",
    "Method",
    "MethodUnavailableError",
    "PairScores",
    "SequenceData",
    "SequenceLike",
    "Verified",
    "create_method",
    "register_method",
]

_FACTORIES: dict[str, Callable[[], Method]] = {}


def _builtin() -> dict[str, Callable[[], Method]]:
    from loopgnn_ros.learn.methods.bow import BowMethod
    from loopgnn_ros.learn.methods.gnn import GnnMethod, GnnRansacMethod
    from loopgnn_ros.learn.methods.vlad import VladMethod
    from loopgnn_ros.learn.methods.whole_image import WholeImageMethod
    from loopgnn_ros.learn.methods.xfeat_ransac import XFeatRansacMethod

    return {
        "vlad": VladMethod,
        "bow": BowMethod,
        "calc": lambda: WholeImageMethod("calc"),
        "loopcnn": lambda: WholeImageMethod("loopcnn"),
        "xfeat-ransac": XFeatRansacMethod,
        "pair-netvlad": lambda: GnnMethod("pair-netvlad"),
        "loopgnn": lambda: GnnMethod("loopgnn"),
        "loopgnn-ransac": GnnRansacMethod,
    }


#: the built-in rows in Table I order (VPR, LCD, GV)
METHOD_NAMES: tuple[str, ...] = (
    "bow",
    "vlad",
    "calc",
    "pair-netvlad",
    "loopcnn",
    "loopgnn",
    "xfeat-ransac",
    "loopgnn-ransac",
)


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
