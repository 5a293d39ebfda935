"""Turn a sequence into scored pairs: clique scoring averaged per pair, or the ``LoopDetector`` path."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.loop_rule import LoopRule
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.types import Keyframe
from loopgnn_ros.learn.methods.scores import PairScores, Verified

if TYPE_CHECKING:
    from loopgnn_ros.learn.methods.sequence_data import SequenceData

__all__ = ["DETECTOR_MODES", "cliques_to_pairs", "node_accepts", "run_detector", "verified_score"]

#: how :func:`run_detector` drives the detector: ``scores`` (score only, verify nothing), ``verify-all``
#: (verify every retrieved candidate: xfeat-ransac) or ``rule`` (the node's loop rule: loopgnn-ransac)
DETECTOR_MODES = ("scores", "verify-all", "rule")


def verified_score(outcome: Verified) -> float:
    """Return the paper's score of a verified pair (xfeat-ransac): its inlier ratio if accepted, else 0."""
    return outcome.inlier_ratio if outcome.accepted else 0.0


def node_accepts(rule: LoopRule, score: float, outcome: Verified) -> bool:
    """Return whether the detector node would publish a verified pair (its :meth:`LoopRule.accepts`).

    ``max_closures``, a per-keyframe cap over all of a keyframe's accepted candidates, is not part of it.
    """
    return rule.accepts(score, outcome.accepted, outcome.inlier_ratio, outcome.T_query_match)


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


def _detector_config(
    data: SequenceData,
    scorer: Any,
    *,
    extractor: str,
    mode: str,
    retrieval: RetrievalConfig | None,
    sequence: SequenceGuideConfig | None,
) -> Any:
    """Return the ``DetectorConfig`` :func:`run_detector` runs in ``mode`` (the settings' loop rule)."""
    from loopgnn_ros.core.detector import DetectorConfig
    from loopgnn_ros.core.vocabulary_adaptation import VocabularyConfig

    rule = data.settings.rule
    threshold = {"scores": 2.0, "verify-all": 0.0, "rule": rule.score_threshold}[mode]
    return DetectorConfig(
        extractor=extractor,
        max_keypoints=data.settings.max_keypoints,
        image_width=data.sequence.intrinsics.width,
        image_height=data.sequence.intrinsics.height,
        retrieval=retrieval or data.settings.retrieval,
        verification=data.settings.verification,
        scorer=str(getattr(scorer, "name", "vlad")),
        score_threshold=threshold,
        max_verifications=rule.max_verifications if mode == "rule" else 0,
        stop_after_accepted=rule.stop_after_accepted if mode == "rule" else 0,
        verified_score=rule.verified_score,
        gnn_weight=rule.gnn_weight,
        min_verified_score=rule.min_verified_score,
        max_rotation_deg=rule.max_rotation_deg,
        score_quantile=rule.score_quantile if mode == "rule" else 0.0,
        # the node's per-keyframe cap decides which accepted pairs are published (the closure columns);
        # every verified pair keeps its rank either way
        max_closures=DetectorConfig.max_closures if mode != "scores" else 0,
        accept_unverified=mode == "scores",
        sequence=(sequence or data.settings.sequence) if mode == "rule" else SequenceGuideConfig(depth=0),
        verification_threads=data.settings.verification_threads,
        # adapted at the keyframe that reaches the count, not on a thread: the rows do not depend on timing
        vocabulary=VocabularyConfig(adapt_after=data.settings.adapt_vocabulary, background=False),
    )


def run_detector(
    data: SequenceData,
    scorer: Any,
    *,
    extractor: str,
    mode: str,
    retrieval: RetrievalConfig | None = None,
    sequence: SequenceGuideConfig | None = None,
    desc: str,
) -> PairScores:
    """Feed every keyframe's precomputed features to a ``LoopDetector`` (the node's code path).

    ``mode`` (:data:`DETECTOR_MODES`): ``scores`` keeps every candidate's clique score, unverified (no
    accept mask); ``verify-all`` verifies every candidate and scores it by its inlier ratio (0 when
    rejected); ``rule`` verifies what the node's loop rule (``settings.rule`` and ``settings.sequence``)
    picks, a verified pair scoring its rank (:meth:`LoopRule.rank`) and the others their clique score.
    In both verifying modes a pair is ``accepted`` when the detector published a closure for it.
    ``retrieval`` and ``sequence`` override the settings' neighbourhood and (``rule`` mode) guide.

    Raises:
        ValueError: if ``mode`` is unknown.
    """
    import time

    from loopgnn_ros.core.detector import LoopDetector
    from loopgnn_ros.core.verify import Verification

    if mode not in DETECTOR_MODES:
        raise ValueError(f"unknown detector mode {mode!r}: choose one of {', '.join(DETECTOR_MODES)}")
    verifying = mode != "scores"
    config = _detector_config(
        data, scorer, extractor=extractor, mode=mode, retrieval=retrieval, sequence=sequence
    )
    feats = data.features(extractor)
    vocab = data.vocabulary(extractor)
    tic = time.perf_counter()

    def verify(query: int, match: int) -> Verification:
        outcome = data.verify(extractor, query, match)
        T = outcome.T_query_match
        return Verification(outcome.accepted, outcome.inlier_ratio, outcome.inliers, 0, T, "")

    detector = LoopDetector(
        config, data.sequence.intrinsics, None, vocab, scorer, pair_verifier=verify if verifying else None
    )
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
            if not cand.verified:  # its clique score, or its rank beside a strong loop of the keyframe
                records.append((*key, float(cand.rank) if mode == "rule" else float(cand.score)))
                continue
            closure = by_match.get(cand.match_id)
            ransac_accepted = cand.rank > 0  # the rank is 0 exactly when RANSAC rejected the pair
            paper_score = float(cand.inlier_ratio) if ransac_accepted else 0.0
            records.append((*key, paper_score if mode == "verify-all" else float(cand.rank)))
            verified[key] = True
            accepted[key] = closure is not None
            if closure is not None:
                poses[key] = np.asarray(closure.T_query_match, dtype=np.float64)
    detector.close()
    data.save_verifications()
    pairs = PairScores.from_records(
        records, verified=verified, poses=poses, accepted=accepted if verifying else None
    )
    pairs.seconds = time.perf_counter() - tic
    return pairs
