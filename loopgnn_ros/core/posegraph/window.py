"""Local windows of the outlier guard: the keyframes, factors and loops near a batch of new loops.

A new loop ``(q, m)`` is checked, and if need be judged by GNC, on a window of the graph: the keyframes
within ``guard_window`` positions (in insertion order) of ``q`` and of ``m`` (and of the ends of any factor
the check finds inconsistent). The local problem holds the prior and odometry factors inside the window,
the odometry factors crossing its border, a prior at each border keyframe outside it (its current estimate,
with its iSAM2 marginal covariance: what the rest of the graph says about it) and the loops with both ends
inside. A window of 0, or one that covers the graph, is the whole graph: no border, the batch problem.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from loopgnn_ros.core.posegraph.gnc import GuardedLoop, factor_keys

__all__ = ["GraphIndex", "LocalProblem", "border_prior", "loop_keys"]


@dataclass
class LocalProblem:
    """The guard's problem on a window: known inlier factors, loops to judge, and the keys it holds."""

    base_factors: list[Any] = field(default_factory=list)  # prior, odometry, border priors: inliers
    loops: list[GuardedLoop] = field(default_factory=list)
    keys: set[int] = field(default_factory=set)


class GraphIndex:
    """Keyframe order and the loops at each keyframe: what the guard's windows are cut from.

    ``base_factors[p]`` (kept by :class:`~.isam.LoopSolver`) is the prior or odometry factor that brought in
    the variable at position ``p``; an odometry factor ties ``p`` to its parent: position ``p - 1`` in a full
    graph, the variable a keyframe hung from in a reduced one (:mod:`.reduction`).
    """

    def __init__(self) -> None:
        self.keys: list[int] = []
        self._position: dict[int, int] = {}
        self._parent: list[int | None] = []  # position of the variable each odometry factor starts at
        self._children: dict[int, list[int]] = {}
        self._loops_at: dict[int, list[GuardedLoop]] = {}
        self._order: dict[int, int] = {}  # id(loop) -> insertion number

    def add_variable(self, key: int, parent: int | None = None) -> None:
        """Append a variable (a keyframe's camera pose); ``parent`` is the key its odometry factor ties to."""
        p = len(self.keys)
        self._position[key] = p
        self.keys.append(key)
        up = None if parent is None else self._position[parent]
        self._parent.append(up)
        if up is not None:
            self._children.setdefault(up, []).append(p)

    def _chained(self, p: int) -> list[int]:
        """Return the positions odometry factors tie to position ``p``: its parent and its children."""
        up = self._parent[p]
        return ([] if up is None else [up]) + self._children.get(p, [])

    def add_loop(self, loop: GuardedLoop) -> None:
        """Index a loop under both of its keyframes."""
        self._order[id(loop)] = len(self._order)
        for key in loop_keys(loop):
            self._loops_at.setdefault(key, []).append(loop)

    def window(self, keys: Iterable[int], width: int) -> set[int]:
        """Return the positions within ``width`` of the given variables' (all positions for width 0)."""
        n = len(self.keys)
        if width <= 0:
            return set(range(n))
        out: set[int] = set()
        for key in keys:
            p = self._position.get(key)
            if p is not None:
                out.update(range(max(0, p - width), min(n, p + width + 1)))
        return out

    def loops_touching(self, positions: Iterable[int]) -> list[GuardedLoop]:
        """Return the loops with at least one end at ``positions``, in insertion order."""
        found: dict[int, GuardedLoop] = {}
        for p in positions:
            for loop in self._loops_at.get(self.keys[p], ()):
                found[id(loop)] = loop
        return sorted(found.values(), key=lambda lp: self._order[id(lp)])

    def looped_before(self, key: int, exclude: set[int], width: int = 3) -> bool:
        """Return True if an active loop (not in ``exclude``, by ``id``) ends within ``width`` of ``key``."""
        p = self._position.get(key)
        if p is None:
            return False
        for q in range(max(0, p - width), min(len(self.keys), p + width + 1)):
            for loop in self._loops_at.get(self.keys[q], ()):
                if loop.active and id(loop) not in exclude:
                    return True
        return False

    def joined_within(self, a: int, b: int, hops: int, base_factors: Sequence[Any], extra: set[int]) -> bool:
        """Return True if a path of at most ``hops`` factors joins keys ``a`` and ``b``.

        The path may use odometry factors and loops that are active or in ``extra`` (by ``id``: the loops
        of the batch in work); a breadth-first search from ``a``, bounded by ``hops``.
        """
        if a not in self._position or b not in self._position:
            return False
        seen = {a}
        frontier = [a]
        for _ in range(hops):
            nxt: list[int] = []
            for key in frontier:
                for other in self._neighbours(key, base_factors, extra):
                    if other == b:
                        return True
                    if other not in seen:
                        seen.add(other)
                        nxt.append(other)
            frontier = nxt
        return False

    def _neighbours(self, key: int, base_factors: Sequence[Any], extra: set[int]) -> list[int]:
        out = [self.keys[c] for c in self._chained(self._position[key])]
        for loop in self._loops_at.get(key, ()):
            if (loop.active or id(loop) in extra) and not loop.failed:
                q, m = loop_keys(loop)
                out.append(m if q == key else q)
        return out

    def border(self, positions: set[int]) -> list[int]:
        """Return the keys just outside ``positions`` that odometry ties to them (a window's border)."""
        out = set[int]()
        for p in positions:
            out.update(b for b in self._chained(p) if b not in positions)
        return [self.keys[b] for b in sorted(out)]

    def local_problem(
        self,
        positions: set[int],
        base_factors: Sequence[Any],
        anchor: Callable[[int], Any],
    ) -> LocalProblem:
        """Return the guard's problem on ``positions`` (live loops only; ``anchor(key)`` holds a border)."""
        problem = LocalProblem()
        border: set[int] = set()
        for p in sorted(positions):
            problem.base_factors.append(base_factors[p])
            problem.keys.add(self.keys[p])
            up = self._parent[p]
            if up is not None and up not in positions:
                border.add(up)
            for child in self._children.get(p, ()):
                if child not in positions:
                    problem.base_factors.append(base_factors[child])
                    border.add(child)
        for p in sorted(border):
            problem.base_factors.append(anchor(self.keys[p]))
            problem.keys.add(self.keys[p])
        inside = {self.keys[p] for p in positions}
        problem.loops = [
            loop
            for loop in self.loops_touching(positions)
            if not loop.failed and all(k in inside for k in loop_keys(loop))
        ]
        return problem


def loop_keys(loop: GuardedLoop) -> tuple[int, int]:
    """Return the gtsam keys a loop's factor ties: its keyframes', or in a reduced graph their anchors'."""
    a, b = factor_keys(loop.factor)
    return a, b


def border_prior(key: int, pose: gtsam.Pose3, covariance: np.ndarray | None) -> Any:
    """Return the prior anchoring a border keyframe at its estimate (its marginal, else a tight one)."""
    if covariance is not None and np.all(np.isfinite(covariance)):
        try:
            return gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Gaussian.Covariance(covariance))
        except RuntimeError:
            pass
    return gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6))
