"""What an evaluated method is: the :class:`Method` protocol, one row of the table.

A method turns one sequence into :class:`~loopgnn_ros.learn.methods.scores.PairScores`: unordered
keyframe pairs ``(query, match)`` with ``query > match``, one score each, and for verifying methods
the verification outcome and relative pose. It reads the shared per-sequence context,
:class:`~loopgnn_ros.learn.methods.sequence_data.SequenceData`.
"""

from __future__ import annotations

from typing import Protocol

from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import SequenceData

__all__ = ["Method"]


class Method(Protocol):
    """An evaluated method: one row of the table.

    New rows (``calc``, ``loopcnn``: a global CNN descriptor scored by cosine) implement this and
    register with :func:`loopgnn_ros.learn.methods.register_method`.
    """

    name: str
    verifies: bool  # has a relative pose (RPE/ATE apply)

    def run(self, data: SequenceData) -> PairScores:
        """Score the pairs of one sequence.

        Raises:
            MethodUnavailableError: when a checkpoint, vocabulary or extractor is missing.
        """
        ...
