"""Turn a sequence into scored pairs: clique scoring averaged per pair, or the ``LoopDetector`` path."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.types import Keyframe
from loopgnn_ros.learn.methods.scores import PairScores, Verified

if TYPE_CHECKING:
    from loopgnn_ros.learn.methods.sequence_data import SequenceData

__all__ = ["cliques_to_pairs", "node_accept_rule", "run_detector", "verified_score"]


def verified_score(outcome: Verified) -> float:
    """Return the score of a verified pair: its inlier ratio if accepted, else 0."""
    return outcome.inlier_ratio if outcome.accepted else 0.0


def node_accept_rule() -> Callable[[Verified], bool]:
    """Return the detector node's accept rule for one verified pair, at the detector's default settings.

    The rule is :func:`loopgnn_ros.core.detector.accepts_loop` with ``DetectorConfig``'s default
    ``max_rotation_deg`` (what :func:`run_detector` runs the node with). The per-keyframe cap
    ``max_closures`` is not part of it: it needs all of a keyframe's candidates, which offline rows
    do not verify.
    """
    from loopgnn_ros.core.detector import DetectorConfig, accepts_loop

    max_rotation_deg = DetectorConfig.max_rotation_deg

    def accepts(outcome: Verified) -> bool:
        return accepts_loop(outcome.accepted, outcome.T_query_match, max_rotation_deg)

    return accepts


def cliques_to_pairs(
    data: SequenceData,
    neighbourhoods: Sequence[npt.NDArray[np.int64]],
    score_clique: Callable[[int, npt.NDArray[np.int64]], np.ndarray],
    desc: str,
) -> PairScores:
    """Score every query's clique and average each pair's scores over the cliques it appears in."""
    records: list[tuple[int, int, float]] = []
    for q in data.progress(range(len(neighbourhoods)), desc):
        cands = neighbourhoods[q]
        if cands.size == 0:
            continue
        scores = np.asarray(score_clique(q, cands), dtype=np.float64).reshape(-1)
        records.extend((q, int(c), float(s)) for c, s in zip(cands, scores, strict=True))
    return PairScores.from_records(records)


def run_detector(
    data: SequenceData,
    scorer: Any,
    *,
    extractor: str,
    verify_all: bool,
    retrieval: RetrievalConfig | None = None,
    desc: str,
) -> PairScores:
    """Feed every keyframe's precomputed features to a ``LoopDetector`` (the node's code path).

    With ``verify_all`` every retrieved candidate is verified and scored by its inlier ratio (0 when
    rejected), and a pair is ``accepted`` when the detector published a closure for it; otherwise
    candidates keep the scorer's score unverified (no accept mask).
    """
    import time

    from loopgnn_ros.core.detector import DetectorConfig, LoopDetector

    config = DetectorConfig(
        extractor=extractor,
        max_keypoints=data.settings.max_keypoints,
        image_width=data.sequence.intrinsics.width,
        image_height=data.sequence.intrinsics.height,
        retrieval=retrieval or data.settings.retrieval,
        verification=data.settings.verification,
        scorer=str(getattr(scorer, "name", "vlad")),
        score_threshold=0.0 if verify_all else 2.0,
        max_verifications=0,
        max_closures=0,  # every accepted pair is scored: the node's per-keyframe cap is not a ranking
        accept_unverified=not verify_all,
        verification_threads=data.settings.verification_threads,
    )
    feats = data.features(extractor)
    vocab = data.vocabulary(extractor)
    tic = time.perf_counter()
    detector = LoopDetector(config, data.sequence.intrinsics, None, vocab, scorer)
    records: list[tuple[int, int, float]] = []
    verified: dict[tuple[int, int], bool] = {}
    poses: dict[tuple[int, int], np.ndarray] = {}
    accepted: dict[tuple[int, int], bool] = {}
    for i in data.progress(range(len(data)), desc):
        keyframe = data.sequence.keyframes[i]
        if keyframe.id != i:
            keyframe = Keyframe(i, keyframe.stamp_ns, keyframe.pose, keyframe.covariance)
        result = detector.process_features(keyframe, feats[i])
        by_match = {c.match_id: c for c in result.closures}
        for cand in result.candidates:
            key = (i, int(cand.match_id))
            if verify_all:
                closure = by_match.get(cand.match_id)
                T = None if closure is None else np.asarray(closure.T_query_match, dtype=np.float64)
                outcome = Verified(bool(cand.accepted), float(cand.inlier_ratio), T)
                data.remember_verification(extractor, i, int(cand.match_id), outcome)
                records.append((*key, verified_score(outcome)))
                verified[key] = cand.verified
                accepted[key] = closure is not None
                if outcome.accepted and T is not None:
                    poses[key] = T
            else:
                records.append((*key, float(cand.score)))
    detector.close()
    pairs = PairScores.from_records(
        records, verified=verified, poses=poses, accepted=accepted if verify_all else None
    )
    pairs.seconds = time.perf_counter() - tic
    return pairs
