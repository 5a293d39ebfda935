"""On-disk cache of a sequence's verification outcomes (one ``.npz`` per features and verification settings).

RANSAC dominates an evaluation's time: xfeat-ransac verifies every retrieved pair, and every later row,
protocol, rule or checkpoint verifies a subset of the same pairs again. Outcomes are stored per
``(query, match)`` keyframe index pair, keyed (in the file name) by the keyframes' stamps, the extractor,
its keypoint budget, the intrinsics and every :class:`~loopgnn_ros.core.verify.VerificationConfig` field,
so a changed setting never reads a stale outcome. Fields added after caches were first written enter the
key only away from the value that reproduces the earlier behaviour (:data:`NEUTRAL_FIELDS`), so the
outcomes cached before they existed stay valid.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.verify import VerificationConfig
from loopgnn_ros.learn.methods.scores import Verified

__all__ = ["NEUTRAL_FIELDS", "VerificationCache", "verification_key"]

_LOG = logging.getLogger(__name__)

#: VerificationConfig fields added later, with the value that verifies as before they existed
NEUTRAL_FIELDS: dict[str, object] = {"max_keypoints": 0, "ratio_iterations": False}


def verification_key(
    stamps: npt.NDArray[np.int64],
    extractor: str,
    max_keypoints: int,
    intrinsics: npt.NDArray[np.float64],
    config: VerificationConfig,
) -> str:
    """Return a short digest of everything a verification outcome depends on besides the pair."""
    digest = hashlib.sha1(np.ascontiguousarray(stamps, dtype=np.int64).tobytes())
    fields = {
        name: value
        for name, value in dataclasses.asdict(config).items()
        if name not in NEUTRAL_FIELDS or value != NEUTRAL_FIELDS[name]
    }
    digest.update(f"{extractor}|{max_keypoints}|{sorted(fields.items())}".encode())
    digest.update(np.ascontiguousarray(intrinsics, dtype=np.float64).tobytes())
    return digest.hexdigest()[:12]


class VerificationCache:
    """Verification outcomes of one sequence under one setting, loaded from and saved to ``path``.

    Args:
        path: the ``.npz`` file (created on the first :meth:`save` with new outcomes); None = memory only.
    """

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._outcomes: dict[tuple[int, int], Verified] = {}
        self._unsaved = 0
        if path is not None and path.is_file():
            self._load(path)

    def __len__(self) -> int:
        """Return the number of cached outcomes."""
        return len(self._outcomes)

    def __contains__(self, pair: tuple[int, int]) -> bool:
        """Return whether the outcome of ``(query, match)`` is cached."""
        return pair in self._outcomes

    def get(self, pair: tuple[int, int]) -> Verified | None:
        """Return the cached outcome of ``(query, match)``, or None."""
        return self._outcomes.get(pair)

    def put(self, pair: tuple[int, int], outcome: Verified) -> None:
        """Cache one outcome (an existing one is kept: the first verification wins)."""
        if pair not in self._outcomes:
            self._outcomes[pair] = outcome
            self._unsaved += 1

    def _load(self, path: Path) -> None:
        try:
            with np.load(path, allow_pickle=False) as data:
                pairs, accepted, ratio = data["pairs"], data["accepted"], data["inlier_ratio"]
                inliers, poses = data["inliers"], data["poses"]
        except (KeyError, ValueError, OSError) as exc:
            _LOG.warning("ignoring unreadable verification cache %s (%s)", path, exc)
            return
        for i, (q, m) in enumerate(pairs.tolist()):
            T = None if np.isnan(poses[i, 0, 0]) else np.asarray(poses[i], dtype=np.float64)
            self._outcomes[(int(q), int(m))] = Verified(
                bool(accepted[i]), float(ratio[i]), T, int(inliers[i])
            )
        _LOG.info("%d cached verification outcomes from %s", len(self._outcomes), path)

    def save(self, min_new: int = 1) -> None:
        """Write the outcomes to ``path`` (atomically) once ``min_new`` are new; no-op in memory only."""
        if self.path is None or self._unsaved < max(1, min_new):
            return
        keys = sorted(self._outcomes)
        outcomes = [self._outcomes[k] for k in keys]
        poses = np.full((len(keys), 4, 4), np.nan)
        for i, outcome in enumerate(outcomes):
            if outcome.T_query_match is not None:
                poses[i] = outcome.T_query_match
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            pairs=np.array(keys, dtype=np.int64).reshape(-1, 2),
            accepted=np.array([o.accepted for o in outcomes], dtype=bool),
            inlier_ratio=np.array([o.inlier_ratio for o in outcomes], dtype=np.float64),
            inliers=np.array([o.inliers for o in outcomes], dtype=np.int64),
            poses=poses,
        )
        tmp.replace(self.path)
        self._unsaved = 0
