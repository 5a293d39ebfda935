"""The per-sequence context every evaluated method reads: :class:`SequenceData` over a :class:`SequenceLike`.

Local features, VLAD descriptors, neighbourhoods and verifications are computed once per sequence in
:class:`SequenceData` and shared by all methods; a shared resource that is missing (extractor,
vocabulary) raises :class:`MethodUnavailableError`, which skips the row and not the run.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.clique import cosine_similarity
from loopgnn_ros.core.index import RetrievalConfig, neighbourhood
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe
from loopgnn_ros.data.cache import LEGACY_PREPARED_SIZE
from loopgnn_ros.learn.methods.feature_cache import load_features, safe_name, save_features
from loopgnn_ros.learn.methods.scores import Verified
from loopgnn_ros.learn.methods.settings import EvalSettings
from loopgnn_ros.learn.methods.verification_cache import VerificationCache, verification_key

__all__ = ["MethodUnavailableError", "SequenceData", "SequenceLike"]

_LOG = logging.getLogger(__name__)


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
        self._verified: dict[str, VerificationCache] = {}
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
        return cfg.eligible(query, cand, self.stamps[cand], int(self.stamps[query]))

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
        feats = load_features(cache, self.stamps) if cache is not None else None
        if feats is None:
            feats = self._extract(extractor)
            if cache is not None:
                save_features(cache, self.stamps, feats)
        self._features[extractor] = feats
        return feats

    def _cache_path(self, extractor: str) -> Path | None:
        digest = hashlib.sha1(self.stamps.tobytes()).hexdigest()[:10]
        size = (self.sequence.intrinsics.width, self.sequence.intrinsics.height)
        at = "" if size == LEGACY_PREPARED_SIZE else f"_{size[0]}x{size[1]}"  # names before sizes: 512x512
        tag = self._tag(extractor)
        name = f"features_{tag}_{self.settings.max_keypoints}{at}_{digest}.npz"
        entry = getattr(self.sequence, "cache_path", None)  # DATA-IO's keyframe cache entry
        if entry is not None:
            return Path(entry) / name
        if self.settings.cache_dir is None:
            return None
        return Path(self.settings.cache_dir) / safe_name(self.name) / name

    def _tag(self, extractor: str) -> str:
        """Return the name ``extractor``'s features are cached under (XFeat's names its runtime)."""
        if extractor != "xfeat":
            return extractor
        from loopgnn_ros.core.features.xfeat import feature_tag

        return feature_tag(self.settings.extractor_backend, self.settings.device)

    def _backend(self, extractor: str) -> str:
        """Return the evaluation's ``extractor_backend`` for XFeat; the others have one runtime."""
        return self.settings.extractor_backend if extractor == "xfeat" else "auto"

    def _extract(self, extractor_name: str) -> list[Features]:
        import time

        from loopgnn_ros.core.features import ExtractorUnavailableError, create_extractor
        from loopgnn_ros.core.features.xfeat_onnx import OnnxUnavailableError

        try:
            extractor = create_extractor(
                extractor_name,
                max_keypoints=self.settings.max_keypoints,
                device=self.settings.device,
                backend=self._backend(extractor_name),
            )
        except (ExtractorUnavailableError, OnnxUnavailableError, ValueError) as exc:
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
        path = (
            given
            or self.settings.local_weights(f"vlad_{extractor}.npz")
            or shipped_vocabulary_path(extractor)
        )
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
        if self.settings.adapt_vocabulary and self.settings.protocol == "paper":
            vocab = self._adapted(vocab, extractor)
        self._vocabularies[extractor] = vocab
        return vocab

    def _adapted(self, base: Any, extractor: str) -> Any:
        """Return ``base`` refitted on the first ``adapt_vocabulary`` keyframes (paper protocol)."""
        from loopgnn_ros.core.vocabulary_adaptation import VocabularyConfig, fit_like, projection_like

        config = VocabularyConfig(adapt_after=self.settings.adapt_vocabulary)
        first = [f.descriptors for f in self.features(extractor)[: config.adapt_after]]
        vocab = fit_like(first[:: config.stride], base, config)
        vocab = vocab.with_projection(projection_like(base, vocab.encode_batch(first)))
        _LOG.info("%s: VLAD vocabulary refitted on its first %d keyframes", self.name, len(first))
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
            self.memo[key] = cosine_similarity(self.vlad(extractor))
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
        causal = self.settings.protocol == "online"
        return [
            neighbourhood(similarity[q], q, cfg, stamps_ns=self.stamps, causal=causal)
            for q in range(len(self))
        ]

    def vlad_neighbourhoods(
        self, extractor: str, config: RetrievalConfig | None = None
    ) -> list[npt.NDArray[np.int64]]:
        """Return the VLAD neighbourhoods (:meth:`neighbourhoods`) in the space ``config.search`` searches.

        ``exact`` (or a vocabulary without a PCA): the raw VLAD cosine; else the cosine in the ``pca_dim``
        leading directions of the vocabulary's PCA (searched exactly, as the detector's ``flat``), the
        ``rerank`` best of it re-ranked by the raw cosine.
        """
        projection = self.vocabulary(extractor).projection
        cfg = (config or self.settings.retrieval).for_projection(projection)
        raw = self.similarity(extractor)
        if cfg.search == "exact" or projection is None:  # no PCA: the detector's fallback, exact raw
            return self.neighbourhoods(raw, cfg)
        searched = cfg.searched_projection(projection)
        key = ("pca-similarity", extractor, searched.dim)
        if key not in self.memo:
            reduced = searched.transform(self.vlad(extractor))
            self.memo[key] = reduced @ reduced.T
        hoods = self.neighbourhoods(self.memo[key], cfg)
        if not cfg.rerank:
            return hoods
        wide = min(cfg.rerank, 10000)
        shortlist = replace(cfg, min_neighbours=wide, max_neighbours=wide)
        out = []
        for q, (hood, short) in enumerate(
            zip(hoods, self.neighbourhoods(self.memo[key], shortlist), strict=True)
        ):
            out.append(short[np.lexsort((short, -raw[q, short]))][: len(hood)])
        return out

    # -------------------------------------------------------------------------------- verification
    def verifications(self, extractor: str) -> VerificationCache:
        """Return the verification outcomes of ``extractor``'s features (on disk with a cache folder)."""
        if extractor not in self._verified:
            features = self._cache_path(extractor)
            path = None
            if features is not None:
                tag = self._tag(extractor)
                key = verification_key(
                    self.stamps,
                    tag,
                    self.settings.max_keypoints,
                    self.sequence.intrinsics.matrix,
                    self.settings.verification,
                )
                path = features.with_name(f"verify_{tag}_{key}.npz")
            self._verified[extractor] = VerificationCache(path)
        return self._verified[extractor]

    def verify(self, extractor: str, query: int, match: int) -> Verified:
        """Verify a pair (cached per extractor): mutual matches, RANSAC, relative pose."""
        cache = self.verifications(extractor)
        known = cache.get((query, match))
        if known is not None:
            return known
        from loopgnn_ros.core.features import extractor_metric
        from loopgnn_ros.core.verify import verify_pair

        feats = self.features(extractor)
        K = self.sequence.intrinsics.matrix
        res = verify_pair(
            feats[query], feats[match], K, K, extractor_metric(extractor), self.settings.verification
        )
        T = None if res.T_query_match is None or not res.accepted else np.asarray(res.T_query_match)
        outcome = Verified(bool(res.accepted), float(res.inlier_ratio), T, int(res.inliers))
        cache.put((query, match), outcome)
        return outcome

    def verify_many(self, extractor: str, pairs: Sequence[tuple[int, int]]) -> list[Verified]:
        """Verify several pairs, on ``settings.verification_threads`` threads (same outcomes, in order)."""
        threads = self.settings.verification_threads
        cache = self.verifications(extractor)
        todo = [(q, m) for q, m in pairs if (q, m) not in cache]
        if threads > 1 and len(todo) > 1:
            self.features(extractor)  # extracted (or loaded) once, before the threads share it
            with ThreadPoolExecutor(min(threads, len(todo))) as pool:
                list(pool.map(lambda pair: self.verify(extractor, *pair), todo))
        outcomes = [self.verify(extractor, q, m) for q, m in pairs]
        cache.save(min_new=500)  # a long run keeps most of what it verified if it is stopped
        return outcomes

    def save_verifications(self) -> None:
        """Write every new verification outcome to the cache folder (no-op without one)."""
        for cache in self._verified.values():
            cache.save()

    def progress(self, items: Sequence[Any] | range, desc: str) -> Iterable[Any]:
        """Wrap ``items`` in a progress bar when enabled."""
        return _progress(items, len(items), f"{self.name}: {desc}", self.settings.progress)
