"""Sessions of the pose graph: separate odometry chains that loop closures join.

Each keyframe carries the odometry session it was recorded in (:mod:`loopgnn_ros.core.sessions`). The first
keyframe of a later session gets no odometry factor to the previous keyframe (its odometry frame is
unrelated) but a loose prior: at the previous keyframe's current estimate (the robot did not move while its
odometry reset), with the large sigmas ``session_prior_sigma_rot|trans``. A session is *anchored* once
accepted loop closures connect it, directly or through other sessions, to the first one; until then its
place in the map is that loose guess, which ``/diagnostics`` and the markers show.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["SessionBook"]


class SessionBook:
    """The session of every keyframe of a graph, and which sessions loops anchor to the first."""

    def __init__(self) -> None:
        self._of: dict[int, int] = {}
        self._starts: dict[int, int] = {}  # session -> its first keyframe id

    def add(self, keyframe_id: int, session: int) -> None:
        """Record a keyframe's session."""
        self._of[int(keyframe_id)] = int(session)
        self._starts.setdefault(int(session), int(keyframe_id))

    def session_of(self, keyframe_id: int) -> int:
        """Return the session of a keyframe of the graph."""
        return self._of[int(keyframe_id)]

    def same_session(self, a: int, b: int) -> bool:
        """Return True if two keyframes of the graph share a session (their odometry is comparable)."""
        return self._of.get(int(a)) == self._of.get(int(b))

    @property
    def sessions(self) -> list[int]:
        """Return the sessions in the order they began."""
        return sorted(self._starts, key=lambda s: self._starts[s])

    def unanchored(self, loops: Iterable[tuple[int, int]]) -> list[int]:
        """Return the sessions that the given (accepted) loops do not connect to the first session."""
        sessions = self.sessions
        if not sessions:
            return []
        parent = {s: s for s in sessions}

        def find(s: int) -> int:
            while parent[s] != s:
                parent[s] = parent[parent[s]]
                s = parent[s]
            return s

        for q, m in loops:
            a, b = self._of.get(int(q)), self._of.get(int(m))
            if a is not None and b is not None and a != b:
                parent[find(a)] = find(b)
        root = find(sessions[0])
        return [s for s in sessions if find(s) != root]
