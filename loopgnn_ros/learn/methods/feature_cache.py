"""On-disk cache of a sequence's local features (one ``.npz`` per extractor and keypoint budget)."""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from loopgnn_ros.core.types import Features

__all__ = ["load_features", "safe_name", "save_features"]

_LOG = logging.getLogger(__name__)


def safe_name(name: str) -> str:
    """Return ``name`` with every character but letters, digits and ``-_.`` replaced by ``_``."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "sequence"


def save_features(path: Path, stamps: np.ndarray, feats: Sequence[Features]) -> None:
    """Write the features of the keyframes stamped ``stamps`` to ``path`` (atomically)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.array([len(f) for f in feats], dtype=np.int64)
    dim = feats[0].descriptors.shape[1] if feats else 0
    dtype = feats[0].descriptors.dtype if feats else np.float32
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        stamps=stamps,
        counts=counts,
        keypoints=np.concatenate([f.keypoints for f in feats]) if feats else np.zeros((0, 2), np.float32),
        descriptors=np.concatenate([f.descriptors for f in feats]) if feats else np.zeros((0, dim), dtype),
        scores=np.concatenate([f.scores for f in feats]) if feats else np.zeros(0, np.float32),
        sizes=np.array([f.image_size for f in feats], dtype=np.int64).reshape(-1, 2),
    )
    tmp.replace(path)


def load_features(path: Path, stamps: np.ndarray) -> list[Features] | None:
    """Return the cached features at ``path`` if they are of the keyframes ``stamps``, else None."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if not np.array_equal(data["stamps"], stamps):
                return None
            offsets = np.r_[0, np.cumsum(data["counts"])]
            kp, desc, sc, sizes = data["keypoints"], data["descriptors"], data["scores"], data["sizes"]
            return [
                Features(
                    keypoints=kp[a:b],
                    descriptors=desc[a:b],
                    scores=sc[a:b],
                    image_size=(int(sizes[i, 0]), int(sizes[i, 1])),
                )
                for i, (a, b) in enumerate(itertools.pairwise(offsets))
            ]
    except (KeyError, ValueError, OSError) as exc:
        _LOG.warning("ignoring unreadable feature cache %s (%s)", path, exc)
        return None
