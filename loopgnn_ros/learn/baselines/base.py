"""What every evaluated method shares: settings, the per-sequence data cache and the scored-pairs result.

A method turns one sequence into :class:`PairScores`: unordered keyframe pairs ``(query, match)`` with
``query > match``, one score each, and for verifying methods the verification outcome and relative
pose. Local features, VLAD descriptors, neighbourhoods and verifications are computed once per
sequence in :class:`SequenceData` and shared by all methods.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.index import RetrievalConfig, neighbour_count
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.core.verify import VerificationConfig

__all__ = [
    "PROTOCOLS",
    "EvalSettings",
    "Method",
    "MethodUnavailableError",
    "PairScores",
    "SequenceData",
    "SequenceLike",
    "Verified",
    "cliques_to_pairs",
    "neighbour_count",
    "run_detector",
    "verified_score",
]

_LOG = logging.getLogger(__name__)

PROTOCOLS = ("online", "paper")


class MethodUnavailableError(RuntimeError):
    """A method cannot run (missing checkpoint, vocabulary or optional extractor); others still can."""


class SequenceLike(Protocol):
    """What the evaluator needs of a sequence (``loopgnn_ros.data.sequence.KeyframeSequence``)."""

    name: str
    intrinsics: CameraIntrinsics
    body_t_camera: np.ndarray
    keyframes: list[Keyframe]
    gt_poses: np.ndarray | None
    loop_gt: np.ndarray | None

    def image(self, i: int) -> np.ndarray:
        """Return the prepared image of keyframe ``i``."""
        ...

    def __len__(self) -> int:
        """Return the number of keyframes."""
        ...


@dataclass(frozen=True)
class EvalSettings:
    """Settings of one evaluation run, shared by all methods.

    Attributes:
        protocol: ``online`` (each keyframe queries its past, through ``LoopDetector``) or ``paper``
            (each keyframe queries all others of its sequence; edge scores averaged over cliques).
        retrieval: VLAD neighbourhood (ratio, floor, cap, recent window).
        verification: matching and RANSAC settings.
        extractor: local features of the VLAD / GNN / RANSAC methods (``bow`` always uses ORB).
        max_keypoints: keypoints per image.
        vocabulary: VLAD vocabulary path; None = the shipped one of ``extractor``.
        bow_vocabulary: BoW tree path; None = the shipped one, else fitted on the evaluated frames.
        checkpoints: method name -> checkpoint path (None = shipped).
        ransac_fraction: loopgnn-ransac verifies this fraction of the scored pairs, best first ...
        ransac_threshold: ... plus every pair scoring above this.
        allow_fit: fit missing VLAD / BoW vocabularies on the evaluated frames (with a warning).
        device: torch device of learned scorers and extractors.
        progress: show tqdm progress bars.
        cache_dir: where per-sequence feature caches (``.npz``) go; None = memory only.
    """

    protocol: str = "online"
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    extractor: str = "xfeat"
    max_keypoints: int = 2048
    vocabulary: Path | None = None
    bow_vocabulary: Path | None = None
    checkpoints: tuple[tuple[str, Path], ...] = ()
    ransac_fraction: float = 0.005
    ransac_threshold: float = 0.9
    allow_fit: bool = True
    device: str = "cpu"
    progress: bool = True
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, not {self.protocol!r}")
        if not 0.0 <= self.ransac_fraction <= 1.0:
            raise ValueError(f"ransac_fraction must be in [0, 1], got {self.ransac_fraction}")

    def checkpoint(self, name: str) -> Path | None:
        """Return the checkpoint path given for method ``name``, or None."""
        return dict(self.checkpoints).get(name)


@dataclass
class PairScores:
    """Scored unordered pairs of one sequence, ``query > match``.

    Attributes:
        query, match: ``[P]`` int64 keyframe indices.
        score: ``[P]`` float64 scores (higher = more likely a loop).
        verified: ``[P]`` bool, geometric verification was run.
        poses: pair index -> estimated ``T_query_match`` (accepted verifications only).
        seconds: wall time of scoring and verification (shared feature extraction excluded).
    """

    query: npt.NDArray[np.int64]
    match: npt.NDArray[np.int64]
    score: npt.NDArray[np.float64]
    verified: npt.NDArray[np.bool_]
    poses: dict[int, npt.NDArray[np.float64]] = field(default_factory=dict)
    seconds: float = 0.0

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
    ) -> PairScores:
        """Build from ``(a, b, score)`` records; a pair scored several times gets its mean score."""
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
        )

    def keys(self) -> list[tuple[int, int]]:
        """Return the ``(query, match)`` pairs."""
        return list(zip(self.query.tolist(), self.match.tolist(), strict=True))


@dataclass(frozen=True)
class Verified:
    """A cached verification outcome of one pair."""

    accepted: bool
    inlier_ratio: float
    T_query_match: npt.NDArray[np.float64] | None


class Method(Protocol):
    """An evaluated method: one row of the table.

    New rows (``calc``, ``loopcnn``: a global CNN descriptor scored by cosine) implement this and
    register in :data:`loopgnn_ros.learn.baselines.METHODS`.
    """

    name: str
    verifies: bool  # has a relative pose (RPE/ATE apply)

    def run(self, data: SequenceData) -> PairScores:
        """Score the pairs of one sequence.

        Raises:
            MethodUnavailableError: when a checkpoint, vocabulary or extractor is missing.
        """
        ...


def _progress(items: Iterable[Any], total: int, desc: str, enabled: bool) -> Iterable[Any]:
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc=desc, unit="kf", leave=False)


class SequenceData:
    """One sequence plus everything computed from it once and shared by every method.

    Args:
        sequence: the keyframes (see :class:`SequenceLike`).
        settings: the evaluation settings.
        labels: ``[N x N]`` bool ground-truth loop matrix (from the poses or the given loop matrix).
    """

    def __init__(self, sequence: SequenceLike, settings: EvalSettings, labels: np.ndarray) -> None:
        n = len(sequence)
        if labels.shape != (n, n):
            raise ValueError(f"loop matrix of {sequence.name} is {labels.shape}, expected ({n}, {n})")
        self.sequence = sequence
        self.settings = settings
        self.labels = np.asarray(labels, dtype=bool)
        self.stamps = np.array([kf.stamp_ns for kf in sequence.keyframes], dtype=np.int64)
        self._features: dict[str, list[Features]] = {}
        self._vocabularies: dict[str, Any] = {}
        self._vlad: dict[str, np.ndarray] = {}
        self._verified: dict[tuple[str, int, int], Verified] = {}
        self.memo: dict[Any, Any] = {}  # method-level results shared between rows (e.g. GNN scores)
        self.extraction_seconds = 0.0

    @property
    def name(self) -> str:
        """Return the sequence name."""
        return self.sequence.name

    def __len__(self) -> int:
        """Return the number of keyframes."""
        return len(self.sequence)

    # ----------------------------------------------------------------- eligibility and ground truth
    def eligible(
        self, query: int, candidates: np.ndarray, config: RetrievalConfig | None = None
    ) -> np.ndarray:
        """Return the mask of ``candidates`` outside the recent window of ``query`` (frames, seconds)."""
        cfg = config or self.settings.retrieval
        cand = np.asarray(candidates, dtype=np.int64)
        mask = np.abs(cand - query) > cfg.exclude_recent
        if cfg.exclude_recent_s > 0:
            mask &= np.abs(self.stamps[cand] - self.stamps[query]) >= round(cfg.exclude_recent_s * 1e9)
        return mask

    def positive_pairs(self, config: RetrievalConfig | None = None) -> set[tuple[int, int]]:
        """Return every ground-truth loop ``(query, match)``, ``query > match``, outside the recent window."""
        q, m = np.nonzero(np.tril(self.labels, k=-1))
        pairs: set[tuple[int, int]] = set()
        for qi in np.unique(q):
            ms = m[q == qi]
            ok = ms[self.eligible(int(qi), ms, config)]
            pairs.update((int(qi), int(mi)) for mi in ok)
        return pairs

    # ----------------------------------------------------------------------------- shared features
    def features(self, extractor: str) -> list[Features]:
        """Return the local features of every keyframe (extracted once; cached on disk if configured).

        Raises:
            MethodUnavailableError: if the extractor is unknown or its optional dependency is missing.
        """
        if extractor in self._features:
            return self._features[extractor]
        cache = self._cache_path(extractor)
        feats = _load_features(cache, self.stamps) if cache is not None else None
        if feats is None:
            feats = self._extract(extractor)
            if cache is not None:
                _save_features(cache, self.stamps, feats)
        self._features[extractor] = feats
        return feats

    def _cache_path(self, extractor: str) -> Path | None:
        digest = hashlib.sha1(self.stamps.tobytes()).hexdigest()[:10]
        name = f"features_{extractor}_{self.settings.max_keypoints}_{digest}.npz"
        entry = getattr(self.sequence, "cache_path", None)  # DATA-IO's keyframe cache entry
        if entry is not None:
            return Path(entry) / name
        if self.settings.cache_dir is None:
            return None
        return Path(self.settings.cache_dir) / _safe(self.name) / name

    def _extract(self, extractor_name: str) -> list[Features]:
        import time

        from loopgnn_ros.core.features import ExtractorUnavailableError, create_extractor

        try:
            extractor = create_extractor(
                extractor_name, max_keypoints=self.settings.max_keypoints, device=self.settings.device
            )
        except (ExtractorUnavailableError, ValueError) as exc:
            raise MethodUnavailableError(f"extractor {extractor_name!r} is unavailable: {exc}") from exc
        tic = time.perf_counter()
        feats: list[Features] = []
        batch = 8
        starts = range(0, len(self.sequence), batch)
        desc = f"{self.name}: {extractor_name} features"
        bar = _progress(starts, len(starts), desc, self.settings.progress)
        for start in bar:
            images = [self.sequence.image(i) for i in range(start, min(start + batch, len(self.sequence)))]
            feats.extend(extractor.extract_batch(images))
        self.extraction_seconds += time.perf_counter() - tic
        _LOG.info("%s: %s features of %d keyframes", self.name, extractor_name, len(feats))
        return feats

    # ---------------------------------------------------------------------------------------- VLAD
    def vocabulary(self, extractor: str) -> Any:
        """Return the VLAD vocabulary of ``extractor`` (given, shipped, or fitted here with a warning).

        Raises:
            MethodUnavailableError: if none exists and fitting is not allowed.
        """
        if extractor in self._vocabularies:
            return self._vocabularies[extractor]
        from loopgnn_ros.core.vlad import VladVocabulary, shipped_vocabulary_path

        given = self.settings.vocabulary if extractor == self.settings.extractor else None
        path = given or shipped_vocabulary_path(extractor)
        if path.is_file():
            vocab = VladVocabulary.load(path)
            if vocab.extractor and vocab.extractor != extractor:
                raise MethodUnavailableError(
                    f"vocabulary {path} was fitted on {vocab.extractor!r}, not {extractor!r}: "
                    "pass the matching --vocabulary"
                )
        elif given is not None or not self.settings.allow_fit:
            raise MethodUnavailableError(
                f"no VLAD vocabulary for {extractor!r} at {path}: fit one with `loopgnn fit-vocab`"
            )
        else:
            _LOG.warning(
                "no VLAD vocabulary for %s at %s: fitting one on %s itself (not held out; pass --vocabulary)",
                extractor,
                path,
                self.name,
            )
            from loopgnn_ros.core.features import extractor_metric

            metric = "cosine" if extractor_metric(extractor) == "cosine" else "euclidean"
            vocab = VladVocabulary.fit(
                [f.descriptors for f in self.features(extractor)], metric=metric, extractor=extractor
            )
        self._vocabularies[extractor] = vocab
        return vocab

    def vlad(self, extractor: str) -> np.ndarray:
        """Return ``[N x C*D]`` VLAD descriptors of every keyframe (computed once)."""
        if extractor not in self._vlad:
            vocab = self.vocabulary(extractor)
            self._vlad[extractor] = np.asarray(
                vocab.encode_batch([f.descriptors for f in self.features(extractor)]), dtype=np.float32
            )
        return self._vlad[extractor]

    def similarity(self, extractor: str) -> np.ndarray:
        """Return the ``[N x N]`` VLAD cosine similarity matrix."""
        key = ("similarity", extractor)
        if key not in self.memo:
            v = self.vlad(extractor)
            unit = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
            self.memo[key] = np.clip(unit @ unit.T, -1.0, 1.0).astype(np.float32)
        result: np.ndarray = self.memo[key]
        return result

    def neighbourhoods(
        self, similarity: np.ndarray, config: RetrievalConfig | None = None
    ) -> list[npt.NDArray[np.int64]]:
        """Return, per query, the retrieved candidates best first under the evaluation protocol.

        ``online``: among earlier keyframes, ``K`` from the number added so far (as ``VladIndex``);
        ``paper``: among all keyframes of the sequence, ``K`` from the sequence length. Both skip the
        recent window.
        """
        cfg = config or self.settings.retrieval
        n = len(self)
        result: list[npt.NDArray[np.int64]] = []
        for q in range(n):
            pool = np.arange(q, dtype=np.int64) if self.settings.protocol == "online" else np.arange(n)
            pool = pool[self.eligible(q, pool, cfg)] if pool.size else pool
            k = min(neighbour_count(q if self.settings.protocol == "online" else n, cfg), pool.size)
            if k <= 0:
                result.append(np.zeros(0, dtype=np.int64))
                continue
            sims = similarity[q, pool]
            order = np.lexsort((pool, -sims))[:k]
            result.append(pool[order])
        return result

    # -------------------------------------------------------------------------------- verification
    def verify(self, extractor: str, query: int, match: int) -> Verified:
        """Verify a pair (cached per extractor): mutual matches, RANSAC, relative pose."""
        key = (extractor, query, match)
        if key not in self._verified:
            from loopgnn_ros.core.features import extractor_metric
            from loopgnn_ros.core.verify import verify_pair

            feats = self.features(extractor)
            K = self.sequence.intrinsics.matrix
            res = verify_pair(
                feats[query], feats[match], K, K, extractor_metric(extractor), self.settings.verification
            )
            T = None if res.T_query_match is None or not res.accepted else np.asarray(res.T_query_match)
            self._verified[key] = Verified(bool(res.accepted), float(res.inlier_ratio), T)
        return self._verified[key]

    def remember_verification(self, extractor: str, query: int, match: int, outcome: Verified) -> None:
        """Store a verification done elsewhere (e.g. inside ``LoopDetector``) for reuse."""
        self._verified.setdefault((extractor, query, match), outcome)

    def progress(self, items: Sequence[Any] | range, desc: str) -> Iterable[Any]:
        """Wrap ``items`` in a progress bar when enabled."""
        return _progress(items, len(items), f"{self.name}: {desc}", self.settings.progress)


def verified_score(outcome: Verified) -> float:
    """Return the score of a verified pair: its inlier ratio if accepted, else 0."""
    return outcome.inlier_ratio if outcome.accepted else 0.0


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "sequence"


def _save_features(path: Path, stamps: np.ndarray, feats: Sequence[Features]) -> None:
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


def _load_features(path: Path, stamps: np.ndarray) -> list[Features] | None:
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
    rejected); otherwise candidates keep the scorer's score unverified.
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
        accept_unverified=not verify_all,
    )
    feats = data.features(extractor)
    vocab = data.vocabulary(extractor)
    tic = time.perf_counter()
    detector = LoopDetector(config, data.sequence.intrinsics, None, vocab, scorer)
    records: list[tuple[int, int, float]] = []
    verified: dict[tuple[int, int], bool] = {}
    poses: dict[tuple[int, int], np.ndarray] = {}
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
                if outcome.accepted and T is not None:
                    poses[key] = T
            else:
                records.append((*key, float(cand.score)))
    pairs = PairScores.from_records(records, verified=verified, poses=poses)
    pairs.seconds = time.perf_counter() - tic
    return pairs
