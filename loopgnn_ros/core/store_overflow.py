"""What the map keeps in RAM once its file system is full: the keyframes that could not be written.

When a write of :class:`~loopgnn_ros.core.store.MapStore` fails because the disk is full, the failed
transaction is rolled back (the file keeps every keyframe written before, intact) and that keyframe and
every later one live here, so detection goes on against the whole map. They are lost on restart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import Features, Keyframe, LoopClosure

__all__ = ["MemoryOverflow"]


@dataclass
class MemoryOverflow:
    """Keyframes, features, VLAD descriptors, embeddings and closures held in memory, by keyframe id."""

    keyframes: dict[int, Keyframe] = field(default_factory=dict)
    features: dict[int, Features] = field(default_factory=dict)
    vlad: dict[int, npt.NDArray[np.float32]] = field(default_factory=dict)
    embeddings: dict[int, npt.NDArray[np.float32]] = field(default_factory=dict)
    closures: dict[tuple[int, int], LoopClosure] = field(default_factory=dict)

    def add(
        self,
        keyframe: Keyframe,
        features: Features,
        vlad: npt.NDArray[np.float32],
        embedding: npt.NDArray[np.float32] | None,
    ) -> None:
        """Hold one keyframe and what belongs to it."""
        kid = int(keyframe.id)
        self.keyframes[kid] = keyframe
        self.features[kid] = features
        self.vlad[kid] = np.asarray(vlad, dtype=np.float32)
        if embedding is not None:
            self.embeddings[kid] = np.asarray(embedding, dtype=np.float32)

    def add_closure(self, closure: LoopClosure) -> None:
        """Hold (or replace) one loop closure."""
        self.closures[(int(closure.query_id), int(closure.match_id))] = closure

    def max_id(self) -> int | None:
        """Return the largest held keyframe id, or None."""
        return max(self.keyframes) if self.keyframes else None

    def __len__(self) -> int:
        """Return the number of keyframes held."""
        return len(self.keyframes)
