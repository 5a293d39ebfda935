"""When a synthetic sequence first revisits a place: the check behind ``loopgnn synth``'s warning.

Only the trajectory is sampled (no world is built, nothing is rendered), so the check is cheap. A revisit
is a ground-truth loop between keyframes at least :data:`RECENT_WINDOW` keyframes apart (closer pairs are
never retrieval candidates).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from loopgnn_ros.core.keyframes import select_keyframes
from loopgnn_ros.data.labels import loop_label_matrix, loop_pairs
from loopgnn_ros.data.synth.bagwriter import RECENT_WINDOW
from loopgnn_ros.data.synth.generator import SynthSequence

__all__ = ["first_revisit_frame", "frames_for_first_revisit"]


def first_revisit_frame(sequence: SynthSequence) -> int | None:
    """Return the index of the first frame that revisits a place seen before, or None if none does."""
    kf = select_keyframes(sequence.stamps_ns, sequence.odom_poses, sequence.dataset.keyframe_distance_m)
    if len(kf) <= RECENT_WINDOW:
        return None
    pairs = loop_pairs(loop_label_matrix(sequence.gt_poses[kf]), min_separation=RECENT_WINDOW)
    return int(kf[int(pairs[:, 1].min())]) if len(pairs) else None


def frames_for_first_revisit(sequence: SynthSequence, max_frames: int = 100_000) -> int | None:
    """Return the fewest frames of the same world and drive that hold a revisit (None up to ``max_frames``).

    Longer sequences are sampled until one revisits; the count is then checked on a sequence of that
    length, since the drive is planned for the requested length.
    """
    n = sequence.n_frames
    while n < max_frames:
        n = min(2 * n, max_frames)
        first = first_revisit_frame(replace(sequence, n_frames=n))
        if first is None:
            continue
        for frames in (first + 1, int(np.ceil((first + 1) * 1.05)), n):
            if first_revisit_frame(replace(sequence, n_frames=frames)) is not None:
                return frames
    return None
