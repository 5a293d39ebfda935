"""What an evaluated method produces: scored keyframe pairs and cached verification outcomes."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["PairScores", "Verified"]


@dataclass
class PairScores:
    """Scored unordered pairs of one sequence, ``query > match``.

    Attributes:
        query, match: ``[P]`` int64 keyframe indices.
        score: ``[P]`` float64 scores (higher = more likely a loop).
        verified: ``[P]`` bool, geometric verification was run.
        poses: pair index -> estimated ``T_query_match`` (accepted verifications only).
        seconds: wall time of scoring and verification (shared feature extraction excluded).
        accepted: ``[P]`` bool, the pairs the detector node would publish as loop closures (its accept
            rule, :func:`loopgnn_ros.core.detector.accepts_loop`); None for rows that do not verify.
    """

    query: npt.NDArray[np.int64]
    match: npt.NDArray[np.int64]
    score: npt.NDArray[np.float64]
    verified: npt.NDArray[np.bool_]
    poses: dict[int, npt.NDArray[np.float64]] = field(default_factory=dict)
    seconds: float = 0.0
    accepted: npt.NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        """Return the number of scored pairs."""
        return int(self.query.shape[0])

    @classmethod
    def from_records(
        cls,
        records: Iterable[tuple[int, int, float]],
        *,
        verified: dict[tuple[int, int], bool] | None = None,
        poses: dict[tuple[int, int], np.ndarray] | None = None,
        accepted: dict[tuple[int, int], bool] | None = None,
    ) -> PairScores:
        """Build from ``(a, b, score)`` records; a pair scored several times gets its mean score.

        ``verified``, ``poses`` and ``accepted`` are keyed by ``(query, match)`` with ``query > match``;
        without ``accepted`` the pairs carry no accept mask.
        """
        sums: dict[tuple[int, int], list[float]] = {}
        for a, b, s in records:
            if a == b:
                continue
            key = (max(a, b), min(a, b))
            entry = sums.setdefault(key, [0.0, 0.0])
            entry[0] += float(s)
            entry[1] += 1.0
        keys = sorted(sums)
        verified = verified or {}
        poses = poses or {}
        index = {k: i for i, k in enumerate(keys)}
        return cls(
            query=np.array([k[0] for k in keys], dtype=np.int64),
            match=np.array([k[1] for k in keys], dtype=np.int64),
            score=np.array([sums[k][0] / sums[k][1] for k in keys], dtype=np.float64),
            verified=np.array([verified.get(k, False) for k in keys], dtype=bool),
            poses={index[k]: np.asarray(T, dtype=np.float64) for k, T in poses.items() if k in index},
            accepted=None
            if accepted is None
            else np.array([accepted.get(k, False) for k in keys], dtype=bool),
        )

    def keys(self) -> list[tuple[int, int]]:
        """Return the ``(query, match)`` pairs."""
        return list(zip(self.query.tolist(), self.match.tolist(), strict=True))


@dataclass(frozen=True)
class Verified:
    """A cached verification outcome of one pair (``inliers``: fundamental-matrix inliers)."""

    accepted: bool
    inlier_ratio: float
    T_query_match: npt.NDArray[np.float64] | None
    inliers: int = 0
