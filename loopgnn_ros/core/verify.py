"""Geometric verification of a loop candidate: mutual matching, fundamental matrix, relative pose.

``verify_pair`` matches the query's and the candidate's descriptors (mutual nearest neighbours, optionally
of each image's ``max_keypoints`` highest-scoring keypoints only), fits a fundamental matrix with
USAC_MAGSAC (or RANSAC) and scores the pair by its inlier ratio. ``verify_many`` verifies a keyframe's
candidates together: the query's descriptors are normalised once and matched against each candidate in
blocks of query rows that stay in the CPU cache; the outcome of each pair is the one ``verify_pair`` gives.
An accepted pair gets its relative camera pose from the essential matrix ``E = K_q^T F K_m`` and
``cv2.recoverPose``: ``T_query_match`` maps match-camera points into the query camera
(``p_query = R p_match + t``), with ``t`` a unit direction (monocular: scale unknown).
Degenerate inputs never raise: they come back rejected, with the reason.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.settings import setting, validate
from loopgnn_ros.core.types import Features

__all__ = [
    "VERIFY_METHODS",
    "Verification",
    "VerificationConfig",
    "estimator_iterations",
    "mutual_matches",
    "top_keypoints",
    "verify_many",
    "verify_pair",
]

_LOG = logging.getLogger(__name__)

#: robust estimators ``VerificationConfig.method`` may name
VERIFY_METHODS: dict[str, int] = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}
_MIN_POINTS_F = 8  # fewest correspondences a fundamental matrix needs
_MIN_POSE_POINTS = 5  # fewest inliers in front of both cameras for a pose
#: inliers the cheirality test of ``recoverPose`` sees (evenly spread over all of them): it only picks one of
#: the four decompositions of E, which is fitted on every inlier, so more points cost time and change nothing
#: (128 instead of 512: 0.65 instead of 1.8 ms of CPU, the same pose on 40 of 40 true XFeat pairs)
_MAX_POSE_POINTS = 128
_SAMPLE_F = 7  # minimal sample of the fundamental matrix (7-point solver)
#: bytes of one block of the query x candidates score matrix, whose row and column maxima are taken before
#: the next block: measured, 4 MB blocks cost ~20 % less CPU than whole 2048 x 2048 matrices (16 MB each),
#: blocks below 1 MB more (per-block overhead)
_BLOCK_BYTES = 1 << 22


@dataclass(frozen=True)
class VerificationConfig:
    """Parameters of matching and robust two-view geometry.

    Attributes:
        method: ``magsac`` (cv2.USAC_MAGSAC, default: faster at equal accuracy) or ``ransac`` (cv2.RANSAC).
        threshold_px: epipolar inlier threshold in pixels.
        confidence: estimator confidence.
        max_iterations: estimator iteration cap. 2000 loses no pair that can be accepted: at the
            accepting inlier ratio 0.5 a 7-point sample is all inliers with p = 1/128, so 2000 samples
            miss every such sample with probability (1 - 1/128)^2000 < 2e-7, while a hopeless pair
            (mostly outliers) no longer runs to 10,000 iterations. ``ratio_iterations`` lowers it to
            the 881 samples that miss with probability 1 - confidence.
        min_matches: fewest mutual matches to attempt verification.
        cosine_threshold: mutual matches of cosine descriptors need a similarity above this.
        ratio_threshold: Lowe ratio for Euclidean descriptors (0 = off).
        hamming_threshold: ORB matches need a Hamming distance at most this.
        min_inlier_ratio: a pair is accepted when inliers / matches reaches this.
        max_keypoints: match only each image's this many highest-scoring keypoints (0 = all of them).
        ratio_iterations: cap the estimator's iterations at the number that draws, with ``confidence``,
            one all-inlier 7-point sample from a pair at ``min_inlier_ratio`` (881 at 0.5 and 0.999): a
            pair that could be accepted is found within it, a hopeless pair stops there
            (:func:`estimator_iterations`; on by default: chosen on the validation world, where it
            cost 0.04 AP and saved ~15 % of a false pair's CPU).
    """

    method: str = setting("magsac", "robust estimator of the fundamental matrix", choices=VERIFY_METHODS)
    threshold_px: float = setting(3.0, "RANSAC inlier threshold (px)", low=0.1, high=100.0)
    confidence: float = setting(0.999, "RANSAC confidence", low=0.5, high=0.999999)
    max_iterations: int = setting(2_000, "RANSAC iterations", low=10, high=1_000_000)
    min_matches: int = setting(16, "mutual matches needed to try a fundamental matrix", low=8, high=100000)
    cosine_threshold: float = setting(
        0.82, "mutual-match cosine threshold (float descriptors)", low=-1.0, high=1.0
    )
    ratio_threshold: float = setting(0.0, "Lowe ratio for euclidean descriptors (0 = off)", low=0.0, high=1.0)
    hamming_threshold: int = setting(64, "largest Hamming distance of an ORB match", low=0, high=256)
    min_inlier_ratio: float = setting(0.5, "inlier ratio a verified loop needs", low=0.0, high=1.0)
    max_keypoints: int = setting(
        0, "highest-scoring keypoints per image that are matched (0 = all)", low=0, high=1_000_000
    )
    ratio_iterations: bool = setting(
        True, "cap RANSAC iterations at what a pair at min_inlier_ratio needs at the confidence"
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Verification:
    """Outcome of verifying one pair.

    Attributes:
        accepted: the pair passed (enough matches, inlier ratio reached, pose recovered).
        inlier_ratio: inliers / matches of the fundamental matrix (0 when not estimated): the verified score.
        inliers: number of fundamental-matrix inliers.
        matches: number of mutual matches.
        T_query_match: 4x4 pose of the match camera in the query camera, unit translation; None when not
            estimated.
        reason: empty when accepted, else why the pair was rejected.
    """

    accepted: bool
    inlier_ratio: float
    inliers: int
    matches: int
    T_query_match: npt.NDArray[np.float64] | None
    reason: str


def top_keypoints(features: Features, k: int) -> Features:
    """Return the ``k`` highest-scoring keypoints of ``features``, best first (all of them when ``k <= 0``).

    Extractors that return their keypoints best first (XFeat, ORB here) cost a slice; ties keep the
    earlier keypoint.
    """
    n = len(features)
    if k <= 0 or n <= k:
        return features
    scores = np.asarray(features.scores)
    if scores.shape[0] != n:
        raise ValueError(f"{scores.shape[0]} scores for {n} keypoints")
    if bool(np.all(scores[:-1] >= scores[1:])):
        keep: slice | npt.NDArray[np.int64] = slice(0, k)
    else:
        keep = np.argsort(-scores, kind="stable")[:k]
    return replace(
        features,
        keypoints=features.keypoints[keep],
        descriptors=features.descriptors[keep],
        scores=features.scores[keep],
    )


def _unit_rows(desc: np.ndarray) -> npt.NDArray[np.float32]:
    """Return float32 rows scaled to unit length (zero rows stay zero)."""
    f = np.asarray(desc, dtype=np.float32)
    return np.ascontiguousarray(f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12))


def _cosine_mutual(
    query: npt.NDArray[np.float32], candidate: npt.NDArray[np.float32], threshold: float
) -> npt.NDArray[np.int64]:
    """Return the mutual best matches above ``threshold`` of unit ``query`` rows with unit ``candidate`` rows.

    The product is computed in blocks of query rows of at most ``_BLOCK_BYTES`` whose row and column
    maxima are taken while the block is in cache. Row ``i``'s best ``j`` is kept when no row scores higher
    at ``j``; exact ties in a column keep the first row, as ``argmax`` would.
    """
    n, width = len(query), len(candidate)
    rows = max(8, _BLOCK_BYTES // (4 * width))
    best = np.empty(n, np.int64)
    best_score = np.empty(n, np.float32)
    col_max = np.full(width, -np.inf, np.float32)
    buf = np.empty((min(rows, n), width), np.float32)
    for start in range(0, n, rows):
        stop = min(start + rows, n)
        block = np.matmul(query[start:stop], candidate.T, out=buf[: stop - start])
        idx = block.argmax(axis=1)
        best[start:stop] = idx
        best_score[start:stop] = block[np.arange(stop - start), idx]
        np.maximum(col_max, block.max(axis=0), out=col_max)
    ia = np.flatnonzero((best_score >= col_max[best]) & (best_score > threshold))
    jb, first = np.unique(best[ia], return_index=True)
    order = np.argsort(ia[first], kind="stable")
    return np.stack([ia[first][order], jb[order]], axis=1).astype(np.int64)


def _mutual_best(scores: np.ndarray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Return the mutual maxima ``(i, j)`` of a score matrix: row i's best is j and column j's best is i."""
    best_ab = np.argmax(scores, axis=1)
    rows = np.arange(scores.shape[0])
    ia = rows[scores[rows, best_ab] >= scores.max(axis=0)[best_ab]]
    jb, first = np.unique(best_ab[ia], return_index=True)
    return ia[first].astype(np.int64), jb.astype(np.int64)


def _empty_matches() -> npt.NDArray[np.int64]:
    return np.zeros((0, 2), np.int64)


def _check_pair(a: np.ndarray, b: np.ndarray) -> bool:
    """Return whether two descriptor arrays can be matched (raise if their dimensions differ)."""
    if a.ndim != 2 or b.ndim != 2 or len(a) == 0 or len(b) == 0:
        return False
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"descriptor dimensions differ: {a.shape[1]} vs {b.shape[1]}")
    return True


def _query_matcher(
    desc_q: np.ndarray, metric: str, config: VerificationConfig
) -> Callable[[np.ndarray], npt.NDArray[np.int64]]:
    """Return a function giving :func:`mutual_matches` of ``desc_q`` with one candidate's descriptors.

    Cosine descriptors of the query are normalised once, here; the function may run on several threads
    at once (NumPy's product releases the GIL).
    """
    q = np.asarray(desc_q)
    if metric != "cosine" or q.ndim != 2 or len(q) == 0:
        return lambda d: mutual_matches(q, d, metric, config)
    unit_q = _unit_rows(q)

    def match(d: np.ndarray) -> npt.NDArray[np.int64]:
        if not _check_pair(q, np.asarray(d)):
            return _empty_matches()
        return _cosine_mutual(unit_q, _unit_rows(d), config.cosine_threshold)

    return match


def _matches_many(
    desc_q: np.ndarray, descs: Sequence[np.ndarray], metric: str, config: VerificationConfig
) -> list[npt.NDArray[np.int64]]:
    """Return :func:`mutual_matches` of ``desc_q`` with each of ``descs`` (the query normalised once)."""
    match = _query_matcher(desc_q, metric, config)
    return [match(d) for d in descs]


def mutual_matches(
    desc_a: np.ndarray, desc_b: np.ndarray, metric: str, config: VerificationConfig = VerificationConfig()
) -> npt.NDArray[np.int64]:
    """Return mutual nearest-neighbour matches ``[M x 2]`` (index in a, index in b), ordered by a.

    ``cosine``: highest dot product of unit descriptors, kept above ``cosine_threshold``;
    ``euclidean``: smallest L2 distance, with an optional Lowe ratio test; ``hamming``: packed uint8
    binary descriptors, OpenCV brute force with cross check, kept at most ``hamming_threshold``.
    """
    a, b = np.asarray(desc_a), np.asarray(desc_b)
    if not _check_pair(a, b):
        return _empty_matches()
    if metric == "hamming":
        if a.dtype != np.uint8 or b.dtype != np.uint8:
            raise ValueError("hamming matching needs packed uint8 descriptors (ORB)")
        matcher = cv2.BFMatcher.create(cv2.NORM_HAMMING, crossCheck=True)
        found = [m for m in matcher.match(a, b) if m.distance <= config.hamming_threshold]
        if not found:
            return _empty_matches()
        return np.array([(m.queryIdx, m.trainIdx) for m in found], np.int64).reshape(-1, 2)
    if metric == "cosine":
        return _cosine_mutual(_unit_rows(a), _unit_rows(b), config.cosine_threshold)
    if metric != "euclidean":
        raise ValueError(f"unknown descriptor metric {metric!r}: expected cosine, euclidean or hamming")
    fa, fb = a.astype(np.float32, copy=False), b.astype(np.float32, copy=False)
    d2 = (fa * fa).sum(1)[:, None] - 2.0 * (fa @ fb.T) + (fb * fb).sum(1)[None, :]
    np.maximum(d2, 0.0, out=d2)
    ia, jb = _mutual_best(-d2)
    if config.ratio_threshold > 0.0 and d2.shape[1] >= 2:
        two = np.partition(d2[ia], 1, axis=1)[:, :2]
        keep = np.sqrt(two[:, 0]) < config.ratio_threshold * np.sqrt(two[:, 1])
        ia, jb = ia[keep], jb[keep]
    order = np.argsort(ia, kind="stable")
    return np.stack([ia[order], jb[order]], axis=1).astype(np.int64)


def estimator_iterations(config: VerificationConfig) -> int:
    """Return the estimator's iteration cap.

    ``max_iterations``, or with ``ratio_iterations`` at most ``ceil(log(1 - confidence) / log(1 - r^7))``
    for ``r = min_inlier_ratio``. Within that many 7-point samples a pair whose inlier ratio reaches ``r``
    draws an all-inlier sample with probability ``confidence``; a pair failing beyond it cannot be accepted.
    """
    if not config.ratio_iterations or config.min_inlier_ratio <= 0.0:
        return config.max_iterations
    p_good = config.min_inlier_ratio**_SAMPLE_F
    if p_good >= 1.0:
        return 1
    needed = math.ceil(math.log(1.0 - config.confidence) / math.log1p(-p_good))
    return max(1, min(config.max_iterations, needed))


def _normalized(points: np.ndarray, K: np.ndarray) -> npt.NDArray[np.float64]:
    """Return pixel points in normalised camera coordinates ``K^-1 [x y 1]``."""
    homog = np.hstack([points, np.ones((len(points), 1))])
    return (np.linalg.solve(K, homog.T).T[:, :2]).astype(np.float64)


def _refit_fundamental(pts_m: np.ndarray, pts_q: np.ndarray, F: np.ndarray) -> npt.NDArray[np.float64]:
    """Return the least-squares (normalised 8-point) fundamental matrix of the inliers, or ``F``."""
    if len(pts_m) < _MIN_POINTS_F:
        return np.asarray(F, np.float64)
    try:
        refit, _ = cv2.findFundamentalMat(pts_m, pts_q, cv2.FM_8POINT)
    except cv2.error:
        return np.asarray(F, np.float64)
    if refit is None or refit.shape != (3, 3) or not np.all(np.isfinite(refit)):
        return np.asarray(F, np.float64)
    return np.asarray(refit, np.float64)


def _reject(reason: str, matches: int, inliers: int = 0, ratio: float = 0.0) -> Verification:
    return Verification(False, ratio, inliers, matches, None, reason)


def verify_pair(  # noqa: PLR0917 - the contract signature
    query: Features,
    match: Features,
    K_query: np.ndarray,
    K_match: np.ndarray | None,
    metric: str,
    config: VerificationConfig = VerificationConfig(),
) -> Verification:
    """Verify a loop candidate geometrically and estimate ``T_query_match`` (unit translation).

    Args:
        query: features of the query keyframe.
        match: features of the candidate keyframe.
        K_query: 3x3 intrinsics of the query image (the prepared image the keypoints refer to).
        K_match: 3x3 intrinsics of the candidate image; None = same as ``K_query``.
        metric: descriptor metric of the extractor (``cosine``, ``euclidean`` or ``hamming``).
        config: matching and estimator parameters.
    """
    return verify_many(query, [match], K_query, K_match, metric, config)[0]


def verify_many(  # noqa: PLR0917 - verify_pair's signature with several candidates
    query: Features,
    matches: Sequence[Features],
    K_query: np.ndarray,
    K_match: np.ndarray | None,
    metric: str,
    config: VerificationConfig = VerificationConfig(),
    map_fn: Callable[[Callable[[int], Verification], Iterable[int]], Iterable[Verification]] = map,
) -> list[Verification]:
    """Verify the query against each candidate (:func:`verify_pair` of each, in order).

    The query's top keypoints and normalised descriptors are computed once and matched against each
    candidate in blocks. ``map_fn`` runs each pair's matching and geometry, the whole cost of a pair
    (e.g. a thread pool's ``map``: NumPy's product and OpenCV's estimator release the GIL); ``K_match`` is
    every candidate's intrinsics (None = ``K_query``).
    """
    Kq = np.asarray(K_query, dtype=np.float64).reshape(3, 3)
    Km = Kq if K_match is None else np.asarray(K_match, dtype=np.float64).reshape(3, 3)
    q = top_keypoints(query, config.max_keypoints)
    ms = [top_keypoints(m, config.max_keypoints) for m in matches]
    match = _query_matcher(q.descriptors, metric, config)

    def one_pair(i: int) -> Verification:
        return _verify_matches(q, ms[i], match(ms[i].descriptors), Kq, Km, config)

    return list(map_fn(one_pair, range(len(ms))))


def _verify_matches(  # noqa: PLR0917
    query: Features,
    match: Features,
    pairs: npt.NDArray[np.int64],
    Kq: npt.NDArray[np.float64],
    Km: npt.NDArray[np.float64],
    config: VerificationConfig,
) -> Verification:
    """Fit the fundamental matrix of one pair's matches, score it and recover the pose if accepted."""
    n = len(pairs)
    if n < max(config.min_matches, _MIN_POINTS_F):
        return _reject(f"too few matches ({n} < {max(config.min_matches, _MIN_POINTS_F)})", n)
    pts_q = np.ascontiguousarray(query.keypoints[pairs[:, 0]], dtype=np.float64)
    pts_m = np.ascontiguousarray(match.keypoints[pairs[:, 1]], dtype=np.float64)
    try:
        # points1 = match, points2 = query: x_query^T F x_match = 0
        F, mask = cv2.findFundamentalMat(
            pts_m,
            pts_q,
            VERIFY_METHODS[config.method],
            config.threshold_px,
            config.confidence,
            estimator_iterations(config),
        )
    except cv2.error as exc:
        return _reject(f"fundamental matrix estimation failed ({exc.err})", n)
    if F is None or mask is None or F.shape[0] < 3 or not np.all(np.isfinite(F[:3])):
        return _reject("fundamental matrix not found", n)
    inlier_mask = mask.reshape(-1).astype(bool)
    inliers = int(inlier_mask.sum())
    ratio = inliers / n
    if ratio < config.min_inlier_ratio:
        return _reject(f"inlier ratio {ratio:.2f} < {config.min_inlier_ratio:.2f}", n, inliers, ratio)
    F = _refit_fundamental(pts_m[inlier_mask], pts_q[inlier_mask], F[:3])
    return _pose(F, pts_m[inlier_mask], pts_q[inlier_mask], Kq, Km, (n, inliers, ratio))


def _pose(  # noqa: PLR0917
    F: npt.NDArray[np.float64],
    pts_m: np.ndarray,
    pts_q: np.ndarray,
    Kq: npt.NDArray[np.float64],
    Km: npt.NDArray[np.float64],
    counts: tuple[int, int, float],
) -> Verification:
    """Return the accepted pair's pose from ``F`` and its inliers (or the rejection if it is degenerate)."""
    n, inliers, ratio = counts
    E = Kq.T @ F @ Km
    norm = float(np.linalg.norm(E))
    if norm < 1e-12 or np.linalg.matrix_rank(E / norm, tol=1e-6) < 2:
        return _reject("degenerate essential matrix", n, inliers, ratio)
    pose_points = np.arange(len(pts_m))
    if len(pose_points) > _MAX_POSE_POINTS:
        pose_points = pose_points[np.linspace(0, len(pose_points) - 1, _MAX_POSE_POINTS).astype(np.int64)]
    n_m = _normalized(pts_m[pose_points], Km)
    n_q = _normalized(pts_q[pose_points], Kq)
    try:
        # recoverPose(E, points1, points2) gives x2 = R x1 + t: points1 = match, points2 = query
        good, R, t, _ = cv2.recoverPose(E / norm, n_m, n_q, np.eye(3))
    except cv2.error as exc:
        return _reject(f"pose recovery failed ({exc.err})", n, inliers, ratio)
    if int(good) < _MIN_POSE_POINTS or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return _reject(f"degenerate essential matrix ({int(good)} points in front)", n, inliers, ratio)
    T = np.eye(4)
    T[:3, :3] = R
    t_vec = np.asarray(t, dtype=np.float64).reshape(3)
    T[:3, 3] = t_vec / max(float(np.linalg.norm(t_vec)), 1e-12)
    return Verification(True, ratio, inliers, n, T, "")
