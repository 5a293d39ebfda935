"""Live vocabulary adaptation: refit the VLAD vocabulary on the map's own keyframes and switch to it.

A vocabulary fitted on the scene's own descriptors separates its places better than the shipped one
(README "Vocabulary adaptation"). Once the map holds ``vocabulary.adapt_after`` keyframes, the detector
clusters the descriptors of every ``stride``-th of them (as ``loopgnn fit-vocab --stride`` does), re-encodes
every keyframe's VLAD row with the new centres, refits the PCA of the reduced-space search on those rows,
and switches: index, map rows and vocabulary at once, between two keyframes. With ``background`` (the
node's default) the refit and the re-encoding run on a thread of their own while the detector keeps
answering from the old vocabulary; keyframes added meanwhile are encoded with the new one at the switch.
Without it (``loopgnn evaluate --adapt-vocabulary``) everything happens at the keyframe that reaches
``adapt_after``, so the outcome does not depend on thread timing. Nothing is lost or duplicated: the map
swaps its rows in one transaction (:mod:`loopgnn_ros.core.store_vocabulary`) and keeps the adapted
vocabulary, which a restart reads back.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.index import VladIndex
from loopgnn_ros.core.map_schema import MapStoreError
from loopgnn_ros.core.projection import VladProjection
from loopgnn_ros.core.settings import setting, validate
from loopgnn_ros.core.store_vocabulary import VocabularyRows
from loopgnn_ros.core.vlad import VladVocabulary, vocabulary_sha

__all__ = [
    "AdaptedVocabulary",
    "VocabularyAdapter",
    "VocabularyConfig",
    "fit_like",
    "projection_like",
    "refit_vocabulary",
    "stored_vocabulary",
    "switch_index",
]

_LOG = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

#: states of :attr:`VocabularyAdapter.state`
STATES = ("off", "waiting", "fitting", "adapted", "failed")


@dataclass(frozen=True)
class VocabularyConfig:
    """When and how the detector adapts its VLAD vocabulary to the scene (parameters ``vocabulary.*``)."""

    adapt_after: int = setting(
        0, "refit the VLAD vocabulary on the map's own keyframes once it holds this many (0 = never)", low=0
    )
    stride: int = setting(2, "every N-th keyframe's descriptors are clustered", low=1, high=1000)
    max_descriptors: int = setting(200_000, "descriptors clustered at most", low=1000, high=10_000_000)
    seed: int = setting(0, "seed of the descriptor sample and the k-means initialisation", low=0)
    background: bool = setting(
        True, "refit on a thread of its own, answering from the old vocabulary until the switch"
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass
class AdaptedVocabulary:
    """A refitted vocabulary and the VLAD rows of the keyframes it re-encoded (by keyframe id)."""

    vocabulary: VladVocabulary
    rows: dict[int, F32]
    clustered: int  # keyframes whose descriptors were clustered


def projection_like(
    like: VladVocabulary, rows: Sequence[F32] | npt.NDArray[np.float32]
) -> VladProjection | None:
    """Return a PCA of ``rows`` of the same size and whitening as ``like``'s, or None (too few rows)."""
    if like.projection is None:
        return None
    dim = like.projection.dim
    if len(rows) <= dim:
        _LOG.warning(
            "%d keyframes are too few for a %d-D PCA: the adapted vocabulary searches the raw VLAD exactly",
            len(rows),
            dim,
        )
        return None
    return VladProjection.fit(np.asarray(rows, np.float32), dim, whiten=like.projection.whiten)


def refit_vocabulary(
    store: VocabularyRows, keyframe_ids: Sequence[int], like: VladVocabulary, config: VocabularyConfig
) -> AdaptedVocabulary:
    """Fit a vocabulary shaped like ``like`` on the map's keyframes and re-encode them with it.

    The centres are fitted on every ``config.stride``-th keyframe's descriptors (same clusters, metric and
    extractor as ``like``); the PCA, if ``like`` has one, on the re-encoded rows of all of them.

    Raises:
        ValueError: if the keyframes hold too few descriptors for the clusters.
    """
    ids = [int(k) for k in keyframe_ids]
    sample = [descriptors for _, descriptors in store.descriptor_sets(ids[:: config.stride])]
    vocabulary = fit_like(sample, like, config)
    rows = {kid: vocabulary.encode(descriptors) for kid, descriptors in store.descriptor_sets(ids)}
    projection = projection_like(like, [rows[k] for k in ids])
    return AdaptedVocabulary(vocabulary.with_projection(projection), rows, len(sample))


def fit_like(
    descriptor_sets: Sequence[np.ndarray], like: VladVocabulary, config: VocabularyConfig
) -> VladVocabulary:
    """Return centres fitted on ``descriptor_sets`` with ``like``'s clusters, metric and extractor (no PCA).

    Raises:
        ValueError: if the sets hold too few descriptors for the clusters.
    """
    return VladVocabulary.fit(
        descriptor_sets,
        n_clusters=like.n_clusters,
        metric="hamming" if like.binary else like.metric,
        extractor=like.extractor,
        seed=config.seed,
        max_descriptors=config.max_descriptors,
    )


class VocabularyAdapter:
    """Decides when the refit starts, runs it (on its own thread or at once) and hands its result over.

    Args:
        config: the adaptation settings.
        adapted: the map already holds an adapted vocabulary (a restart): never refit again.
    """

    def __init__(self, config: VocabularyConfig, *, adapted: bool = False) -> None:
        self.config = config
        self.state = "adapted" if adapted else ("waiting" if config.adapt_after > 0 else "off")
        self._executor: ThreadPoolExecutor | None = None
        self._future: Future[AdaptedVocabulary] | None = None

    def due(self, map_size: int) -> bool:
        """Return True when the refit should start now (the map has reached ``adapt_after``)."""
        return self.state == "waiting" and map_size >= self.config.adapt_after

    def start(self, job: Callable[[], AdaptedVocabulary]) -> AdaptedVocabulary | None:
        """Start the refit; return its result at once without ``background``, else None (:meth:`ready`)."""
        self.state = "fitting"
        if not self.config.background:
            return self._outcome(job)
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="loopgnn-vocabulary")
        self._future = self._executor.submit(job)
        return None

    def ready(self) -> AdaptedVocabulary | None:
        """Return the background refit's result once it has finished (once), else None."""
        future = self._future
        if future is None or not future.done():
            return None
        self._future = None
        self._stop()
        return self._outcome(future.result)

    def _outcome(self, job: Callable[[], AdaptedVocabulary]) -> AdaptedVocabulary | None:
        try:
            return job()
        except (ValueError, KeyError, RuntimeError, MemoryError) as exc:  # keep detecting
            self.failed(f"{type(exc).__name__}: {exc}")
            return None

    def failed(self, reason: str) -> None:
        """Record that the adaptation was abandoned; the detector keeps its vocabulary."""
        self.state = "failed"
        _LOG.error("vocabulary adaptation abandoned (%s): the detector keeps its vocabulary", reason)

    def wait(self) -> AdaptedVocabulary | None:
        """Block until a background refit has finished and return its result (None if none runs)."""
        if self._future is None:
            return None
        self._future.exception()  # waits; a failure is reported by ready()
        return self.ready()

    def _stop(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def close(self) -> None:
        """Wait for a running refit and drop its result (the detector is shutting down)."""
        if self._future is not None:
            self._future.exception()
            self._future = None
            self.state = "waiting"
        self._stop()


def stored_vocabulary(store: VocabularyRows | None, base_sha: str) -> VladVocabulary | None:
    """Return the vocabulary a map was adapted to, if it holds one (adapted from ``base_sha``).

    Raises:
        MapStoreError: if the map was adapted from another vocabulary or its stored one is corrupt.
    """
    stored = None if store is None else store.adapted_vocabulary()
    if store is None or stored is None:
        return None
    data, base = stored
    path = getattr(store, "path", None)
    if base != base_sha:
        raise MapStoreError(
            f"map {path} adapted its vocabulary from vocabulary_sha={base!r}, but the detector runs "
            f"with {base_sha!r}: use the same vocabulary_path or point map_path at a new file"
        )
    try:
        vocabulary = VladVocabulary.from_bytes(data, f"the adapted vocabulary of map {path}")
    except ValueError as exc:
        raise MapStoreError(str(exc)) from exc
    _LOG.info("map %s holds a vocabulary adapted to its scene: using it", path)
    return vocabulary


def switch_index(
    store: VocabularyRows, index: VladIndex, adapted: AdaptedVocabulary, base_sha: str
) -> VladIndex:
    """Re-encode what the refit has not, swap the map's rows and return the index of the new rows.

    Keyframes added while a background refit ran are encoded here from their stored descriptors.

    Raises:
        MapStoreError: if the map cannot take the new rows (it keeps the old ones).
    """
    vocabulary, rows = adapted.vocabulary, adapted.rows
    ids, stamps = index.ids, index.stamps_ns
    late = [int(k) for k in ids if int(k) not in rows]
    rows.update((kid, vocabulary.encode(desc)) for kid, desc in store.descriptor_sets(late))
    matrix = np.vstack([rows[int(k)] for k in ids]).astype(np.float32, copy=False)
    store.replace_vocabulary(vocabulary.to_bytes(), vocabulary_sha(vocabulary), base_sha, rows)
    new_index = VladIndex(vocabulary.dim, index.config, projection=vocabulary.projection)
    new_index.extend(ids.tolist(), stamps.tolist(), matrix)
    _LOG.info(
        "VLAD vocabulary adapted to the scene: fitted on %d keyframes, %d re-encoded (%d while it ran)",
        adapted.clustered,
        len(ids),
        len(late),
    )
    return new_index
