"""LoopDetector: one keyframe in, loop closures out; the one code path for the live node and evaluation.

Per keyframe: extract local features → VLAD → retrieve the top-k% past keyframes (minus a recent
window) → node embedding (once per keyframe, stored) → score the clique → verify the best candidates
with RANSAC, plus those continuing a loop just confirmed (:mod:`loopgnn_ros.core.sequence_guide`) →
loop closures. A keyframe joins the index and the map only after its own query: it never matches itself.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core import detection
from loopgnn_ros.core.clique import cosine_similarity
from loopgnn_ros.core.detection import Candidate, DetectionResult, closure_covariance
from loopgnn_ros.core.detector_config import DetectorConfig
from loopgnn_ros.core.features import Extractor, extractor_metric
from loopgnn_ros.core.index import VladIndex
from loopgnn_ros.core.score_quantile import ScoreQuantile
from loopgnn_ros.core.scoring import CliqueScorer, ImageScorer
from loopgnn_ros.core.sequence_guide import SequenceGuide
from loopgnn_ros.core.store import MapMetadata, MapStore, MapStoreError
from loopgnn_ros.core.types import CameraIntrinsics, Features, Keyframe, LoopClosure
from loopgnn_ros.core.verify import Verification, verify_many
from loopgnn_ros.core.vlad import VladVocabulary, vocabulary_sha
from loopgnn_ros.core.vocabulary_adaptation import (
    AdaptedVocabulary,
    VocabularyAdapter,
    refit_vocabulary,
    stored_vocabulary,
    switch_index,
)

__all__ = [
    "STAGES",
    "Candidate",
    "DetectionResult",
    "DetectorConfig",
    "LoopDetector",
    "closure_covariance",
    "vocabulary_sha",
]

_LOG = logging.getLogger(__name__)

#: keys of :attr:`DetectionResult.timings_ms`
STAGES = ("extract", "vlad", "embed", "retrieval", "gnn", "verify", "total")


class LoopDetector:
    """Detect loops keyframe by keyframe against an incremental map.

    Args:
        config: detector settings.
        intrinsics: intrinsics of the prepared images (``image_width x image_height``).
        extractor: local feature extractor; None when only :meth:`process_features` is used.
        vocabulary: VLAD vocabulary of the extractor's descriptors.
        scorer: clique scorer (see :func:`loopgnn_ros.core.scoring.create_scorer`).
        store: persistent map; None keeps an in-memory one. A store that already holds keyframes is
            loaded into the index and new keyframes continue after its largest id.
        pair_verifier: ``(query_id, match_id) -> Verification`` replacing the detector's own
            :func:`~loopgnn_ros.core.verify.verify_pair` call (offline evaluation reuses cached outcomes
            through it); None = verify here.

    Raises:
        ValueError: if the vocabulary was fitted for another extractor.
        loopgnn_ros.core.store.MapStoreError: if the store was built with another extractor/vocabulary.
    """

    def __init__(  # noqa: PLR0917 - the contract's positional signature
        self,
        config: DetectorConfig,
        intrinsics: CameraIntrinsics,
        extractor: Extractor | None,
        vocabulary: VladVocabulary,
        scorer: CliqueScorer,
        store: MapStore | None = None,
        *,
        pair_verifier: Callable[[int, int], Verification] | None = None,
    ) -> None:
        if vocabulary.extractor and vocabulary.extractor != config.extractor:
            raise ValueError(
                f"vocabulary was fitted on {vocabulary.extractor!r} descriptors but the detector uses "
                f"{config.extractor!r}: pass the matching vocabulary (loopgnn fit-vocab)"
            )
        if extractor is not None and extractor.name != config.extractor:
            raise ValueError(
                f"extractor {extractor.name!r} does not match config.extractor {config.extractor!r}"
            )
        self.config = config
        self.intrinsics = intrinsics
        self.extractor = extractor
        self._base_sha = vocabulary_sha(vocabulary)
        adapted = stored_vocabulary(store, self._base_sha)
        self.vocabulary = adapted or vocabulary
        self.scorer = scorer
        self.metric = extractor.metric if extractor is not None else extractor_metric(config.extractor)
        descriptor_dim = int(vocabulary.centers.shape[1])
        meta = MapMetadata(config.extractor, vocabulary_sha(self.vocabulary), descriptor_dim)
        if store is None:
            store = MapStore(None, meta)
        else:
            store.check_metadata(meta)
        self.store = store
        self.index = VladIndex(vocabulary.dim, config.retrieval, projection=self.vocabulary.projection)
        self._adapter = VocabularyAdapter(config.vocabulary, adapted=adapted is not None)
        self._embeddings: dict[int, npt.NDArray[np.float32]] = {}
        self._last_stamp: int | None = None
        self.guide = SequenceGuide(config.sequence)
        self._quantile = ScoreQuantile()
        self._pool: ThreadPoolExecutor | None = None
        self._pair_verifier = pair_verifier
        self._reload()

    def _reload(self) -> None:
        """Rebuild the index (raw rows, and the faiss index of a PCA search) and embeddings from the map."""
        count, last_stamp = self.index.extend_from(self.store.vlad_descriptors())
        if count:
            self._last_stamp = last_stamp
        for keyframe_id, embedding in self.store.embeddings():
            self._embeddings[keyframe_id] = embedding
        if count:
            _LOG.info("loaded %d keyframes from the map; new ids start at %d", count, self.next_id)

    def restart_clock(self) -> None:
        """Accept keyframes stamped before the last one from now on (the clock jumped back).

        A bag replayed in a loop restarts its stamps; ids still increase, so every keyframe stays unique.
        """
        self._last_stamp = None

    @property
    def next_id(self) -> int:
        """Return the id the next keyframe should carry."""
        return self.store.next_id()

    def __len__(self) -> int:
        """Return the number of keyframes in the map."""
        return len(self.index)

    def process(self, keyframe: Keyframe, image: npt.NDArray[np.uint8]) -> DetectionResult:
        """Extract features from a prepared image and run :meth:`process_features`.

        Raises:
            RuntimeError: if the detector was built without an extractor.
        """
        if self.extractor is None:
            raise RuntimeError("this LoopDetector has no extractor: pass one or call process_features")
        start = time.perf_counter()
        features = self.extractor.extract(image)
        extract_ms = (time.perf_counter() - start) * 1e3
        return self._run(keyframe, features, extract_ms, start, image)

    def process_features(
        self, keyframe: Keyframe, features: Features, image: npt.NDArray[np.uint8] | None = None
    ) -> DetectionResult:
        """Detect loops of a keyframe whose local features are already extracted, then add it to the map.

        ``image``, the prepared image the features came from, is needed by whole-image scorers only.

        Raises:
            ValueError: if the keyframe id does not follow the map's ids, its stamp goes back in time, or
                a whole-image scorer gets no image.
        """
        return self._run(keyframe, features, 0.0, time.perf_counter(), image)

    def _run(
        self,
        keyframe: Keyframe,
        features: Features,
        extract_ms: float,
        start: float,
        image: npt.NDArray[np.uint8] | None,
    ) -> DetectionResult:
        if keyframe.id < self.next_id:
            raise ValueError(f"keyframe id {keyframe.id} must be at least the map's next id {self.next_id}")
        if self._last_stamp is not None and keyframe.stamp_ns < self._last_stamp:
            raise ValueError(
                f"keyframe stamp {keyframe.stamp_ns} is older than the last keyframe's {self._last_stamp}"
            )
        self._switch(self._adapter.ready())
        timings = dict.fromkeys(STAGES, 0.0)
        timings["extract"] = extract_ms
        tic = time.perf_counter()
        vlad = self.vocabulary.encode(features.descriptors).astype(np.float32, copy=False)
        timings["vlad"] = (time.perf_counter() - tic) * 1e3

        tic = time.perf_counter()
        embedding = self._embed(features, image)
        timings["embed"] = (time.perf_counter() - tic) * 1e3

        tic = time.perf_counter()
        ids, sims = self.index.query(vlad, stamp_ns=keyframe.stamp_ns) if len(self.index) else ([], [])
        ids = np.asarray(ids, dtype=np.int64)
        sims = np.asarray(sims, dtype=np.float32)
        timings["retrieval"] = (time.perf_counter() - tic) * 1e3

        candidates: list[Candidate] = []
        closures: list[LoopClosure] = []
        if ids.size:
            tic = time.perf_counter()
            scores = self._score(ids, vlad, embedding)
            timings["gnn"] = (time.perf_counter() - tic) * 1e3
            tic = time.perf_counter()
            candidates, closures = self._verify(keyframe, features, ids, sims, scores)
            timings["verify"] = (time.perf_counter() - tic) * 1e3

        self.index.add(keyframe.id, keyframe.stamp_ns, vlad)
        self.store.add(keyframe, features, vlad, embedding)
        for closure in closures:
            self.store.add_closure(closure)
        if embedding is not None:
            self._embeddings[keyframe.id] = np.asarray(embedding, dtype=np.float32)
        self._last_stamp = keyframe.stamp_ns
        if self._adapter.due(len(self.index)):
            ids, like, cfg = self.index.ids.tolist(), self.vocabulary, self.config.vocabulary
            self._switch(self._adapter.start(lambda: refit_vocabulary(self.store, ids, like, cfg)))
        timings["total"] = (time.perf_counter() - start) * 1e3
        return DetectionResult(keyframe.id, candidates, closures, timings)

    def _embed(
        self, features: Features, image: npt.NDArray[np.uint8] | None
    ) -> npt.NDArray[np.float32] | None:
        if not self.scorer.needs_embedding or not isinstance(self.scorer, ImageScorer):
            return self.scorer.embed(features) if self.scorer.needs_embedding else None
        if image is None:
            raise ValueError(f"scorer {self.scorer.name} describes whole images: pass the keyframe's image")
        return self.scorer.embed_image(image)

    @property
    def vocabulary_state(self) -> str:
        """Return the vocabulary adaptation's state: off, waiting, fitting, adapted or failed."""
        return self._adapter.state

    def finish_adaptation(self) -> bool:
        """Wait for a running background refit and switch to its vocabulary; True if it switched."""
        result = self._adapter.wait()
        self._switch(result)
        return result is not None and self._adapter.state == "adapted"

    def _switch(self, adapted: AdaptedVocabulary | None) -> None:
        """Swap the map's rows, the index and the vocabulary for an adapted vocabulary's (if any)."""
        if adapted is None:
            return
        try:
            self.index = switch_index(self.store, self.index, adapted, self._base_sha)
        except MapStoreError as exc:
            self._adapter.failed(str(exc))
            return
        self.vocabulary = adapted.vocabulary
        self._adapter.state = "adapted"

    def _score(
        self,
        ids: npt.NDArray[np.int64],
        vlad: npt.NDArray[np.float32],
        embedding: npt.NDArray[np.float32] | None,
    ) -> npt.NDArray[np.float32]:
        rows = np.vstack([vlad[None, :], self.index.descriptors(ids.tolist())]).astype(np.float32)
        similarity = cosine_similarity(rows)
        embeddings = None
        if self.scorer.needs_embedding:
            if embedding is None:
                raise RuntimeError(f"scorer {self.scorer.name} needs embeddings but returned none")
            missing = [int(i) for i in ids if int(i) not in self._embeddings]
            if missing:
                raise RuntimeError(
                    f"keyframes {missing[:5]} have no stored embedding for scorer {self.scorer.name}: "
                    "the map was built with another scorer; point map_path at a new file"
                )
            embeddings = np.vstack([embedding[None, :], *[self._embeddings[int(i)][None, :] for i in ids]])
        scores = np.asarray(self.scorer.score(embeddings, similarity), dtype=np.float32).reshape(-1)
        if scores.shape[0] != ids.shape[0]:
            raise RuntimeError(
                f"scorer {self.scorer.name} returned {scores.shape[0]} scores for {ids.shape[0]}"
            )
        return scores

    def _verify_all(self, query_id: int, features: Features, match_ids: list[int]) -> list[Verification]:
        """Verify the query against each match, in order.

        The query is normalised once; each pair's matching and geometry run on ``verification_threads``
        threads.
        """
        cfg = self.config
        map_fn: Any = map
        if cfg.verification_threads > 1 and len(match_ids) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(cfg.verification_threads, thread_name_prefix="loopgnn-verify")
            map_fn = self._pool.map
        if self._pair_verifier is not None:
            pair_verifier = self._pair_verifier
            return list(map_fn(lambda m: pair_verifier(query_id, m), match_ids))
        matches = [self.store.features(m) for m in match_ids]  # SQLite reads stay on this thread
        K = self.intrinsics.matrix
        return verify_many(features, matches, K, K, self.metric, cfg.verification, map_fn=map_fn)

    def close(self) -> None:
        """Stop the verification threads (a later keyframe starts them again) and a running refit."""
        self._adapter.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _verify(
        self,
        keyframe: Keyframe,
        features: Features,
        ids: npt.NDArray[np.int64],
        sims: npt.NDArray[np.float32],
        scores: npt.NDArray[np.float32],
    ) -> tuple[list[Candidate], list[LoopClosure]]:
        cfg = self.config
        rule = cfg.rule
        # decide first which candidates are verified (the guide only looks at earlier keyframes) ...
        to_verify: list[int] = []
        if cfg.accept_unverified:
            order = rule.order(scores, sims)
        else:
            order, to_verify = rule.select(
                scores,
                sims,
                lambda k: self.guide.suggests(keyframe.id, int(ids[k])),
                self._quantile.threshold(rule.score_quantile),
            )
        self._quantile.add(scores)
        # ... then verify them, in parallel when configured, and collect the outcomes in order
        outcomes = rule.verify_in_order(
            to_verify,
            scores,
            lambda part: self._verify_all(keyframe.id, features, [int(ids[k]) for k in part]),
            cfg.verification_threads,
        )
        candidates: list[Candidate] = []
        closures: list[LoopClosure] = []
        confirmed: list[bool] = []
        for k in order:
            match_id, score, sim = int(ids[k]), float(scores[k]), float(sims[k])
            result = outcomes.get(k)
            confirmed.append(result is not None and rule.confirms(result.accepted, result.T_query_match))
            if result is None:
                accepted = cfg.accept_unverified and score >= cfg.score_threshold
                candidates.append(Candidate(match_id, sim, score, False, 0.0, accepted, score))
                continue
            ratio = float(result.inlier_ratio)
            accepted = rule.accepts(score, result.accepted, ratio, result.T_query_match)
            # the guide follows what RANSAC confirmed, whether or not the accept rule publishes it
            self.guide.observe(keyframe.id, match_id, confirmed[-1], ratio)
            candidates.append(
                Candidate(
                    match_id, sim, score, True, ratio, accepted, rule.rank(score, result.accepted, ratio)
                )
            )
            if accepted and result.T_query_match is not None:
                match = self.store.keyframe(match_id)
                closures.append(
                    LoopClosure(
                        query_id=keyframe.id,
                        match_id=match_id,
                        query_stamp_ns=keyframe.stamp_ns,
                        match_stamp_ns=match.stamp_ns,
                        T_query_match=np.asarray(result.T_query_match, dtype=np.float64),
                        metric_scale=False,
                        covariance=closure_covariance(result.inliers),
                        score=score,
                        inlier_ratio=float(result.inlier_ratio),
                        inliers=int(result.inliers),
                    )
                )
        candidates = detection.rank_neighbours(cfg.sequence, candidates, confirmed)
        return detection.cap_closures(candidates, closures, cfg.max_closures)
