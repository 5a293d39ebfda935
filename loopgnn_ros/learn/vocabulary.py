"""VLAD vocabularies fitted on a sequence's own keyframes: ``loopgnn fit-vocab``'s fit, and training's.

:func:`fit_vlad` is the one procedure (centres, then the PCA of the fit frames' VLAD rows) behind
``loopgnn fit-vocab`` and ``loopgnn train --per-sequence-vocabulary``; :class:`OwnVocabularies` gives
each training or validation pool a vocabulary fitted on its own keyframes, cached on disk under a name
keyed by the keyframes' descriptors and the fit settings.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from loopgnn_ros.core.vlad import VladVocabulary

__all__ = ["OwnVocabularies", "VocabularyFit", "fit_vlad", "vocabulary_key"]

_LOG = logging.getLogger(__name__)


class DescriptorCache(Protocol):
    """What a fit reads of a sequence (:class:`loopgnn_ros.learn.dataset.DescriptorCache`)."""

    name: str
    extractor: str

    def descriptor_set(self, i: int) -> np.ndarray:
        """Return keyframe ``i``'s descriptors."""
        ...

    def __len__(self) -> int:
        """Return the number of keyframes."""
        ...


@dataclass(frozen=True)
class VocabularyFit:
    """Settings of a VLAD vocabulary fit (``loopgnn fit-vocab``'s defaults, with its ``--stride 2``)."""

    clusters: int = 64
    seed: int = 0
    max_descriptors: int = 200_000
    stride: int = 2
    pca_dim: int = 256
    whiten: bool = False


def vocabulary_key(vocabulary: VladVocabulary) -> str:
    """Return a short digest of a vocabulary's centres and metric (what VLAD rows depend on)."""
    digest = hashlib.sha1(np.ascontiguousarray(vocabulary.centers, np.float32).tobytes())
    digest.update(vocabulary.metric.encode())
    return digest.hexdigest()[:12]


def fit_vlad(
    descriptors: Sequence[np.ndarray],
    *,
    metric: str,
    extractor: str,
    fit: VocabularyFit = VocabularyFit(),
    keep_centres: VladVocabulary | None = None,
) -> VladVocabulary:
    """Fit VLAD centres (or keep ``keep_centres``') and the PCA of the fit images' VLAD rows.

    Args:
        descriptors: one ``[N_i x D]`` descriptor array per fit image (already strided).
        metric: the extractor's descriptor metric.
        extractor: extractor name stored with the vocabulary.
        fit: clusters, seed, descriptor budget and PCA (``stride`` is the caller's).
        keep_centres: keep these centres and fit only the projection.
    """
    from loopgnn_ros.core.projection import VladProjection

    vocabulary = keep_centres or VladVocabulary.fit(
        descriptors,
        n_clusters=fit.clusters,
        metric=metric,
        extractor=extractor,
        seed=fit.seed,
        max_descriptors=fit.max_descriptors,
    )
    if fit.pca_dim <= 0:
        return vocabulary.with_projection(None)
    if fit.pca_dim >= len(descriptors):
        _LOG.warning(
            "no PCA saved: a %d-D PCA needs more than %d fit images (retrieval searches the raw VLAD)",
            fit.pca_dim,
            len(descriptors),
        )
        return vocabulary.with_projection(None)
    vlads = vocabulary.encode_batch(descriptors)
    projection = VladProjection.fit(vlads, fit.pca_dim, whiten=fit.whiten)
    kept = float(projection.eigenvalues.sum() / max(np.var(vlads, axis=0, ddof=1).sum(), 1e-12))
    _LOG.info(
        "PCA %d -> %d (whiten %s) keeps %.1f %% of the variance",
        vocabulary.dim,
        fit.pca_dim,
        fit.whiten,
        100 * kept,
    )
    return vocabulary.with_projection(projection)


def _metric(extractor: str) -> str:
    """Return extractor ``extractor``'s descriptor metric (cosine for names the registry does not know)."""
    from loopgnn_ros.core.features import extractor_metric

    try:
        return extractor_metric(extractor)
    except ValueError:
        return "cosine"


class OwnVocabularies:
    """Per-pool vocabularies for :func:`~loopgnn_ros.learn.dataset.build_pools`: own, or the base one.

    A pool (one sequence, or the sequences of one world, whose cross-sequence similarities must share a
    space) gets a vocabulary fitted on its own keyframes with probability ``probability``, else ``base``.

    Args:
        base: the shipped (or given) vocabulary.
        fit: the fit settings.
        probability: chance that a pool gets its own vocabulary (1 = always).
        seed: seed of that draw.
        cache_dir: folder of fitted vocabularies (None: fit every time).
    """

    def __init__(
        self,
        base: VladVocabulary,
        fit: VocabularyFit = VocabularyFit(),
        *,
        probability: float = 1.0,
        seed: int = 0,
        cache_dir: Path | None = None,
    ) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {probability}")
        self.base = base
        self.fit = fit
        self.probability = probability
        self.cache_dir = cache_dir
        self._rng = np.random.default_rng(seed)
        self.chosen: dict[str, str] = {}  # pool name -> "own:<key>" or "base:<key>"

    def __call__(self, members: Sequence[DescriptorCache]) -> VladVocabulary:
        """Return the vocabulary of a pool of ``members`` (drawn once per pool, in call order)."""
        name = "+".join(c.name for c in members)
        own = self.probability >= 1.0 or bool(self._rng.random() < self.probability)
        vocabulary = self.own(members) if own else self.base
        self.chosen[name] = f"{'own' if own else 'base'}:{vocabulary_key(vocabulary)}"
        return vocabulary

    def own(self, members: Sequence[DescriptorCache]) -> VladVocabulary:
        """Return the vocabulary fitted on every ``fit.stride``-th keyframe of ``members`` (cached)."""
        sets = [c.descriptor_set(i) for c in members for i in range(0, len(c), max(self.fit.stride, 1))]
        path = self._path(members, sets)
        if path is not None and path.is_file():
            return VladVocabulary.load(path)
        extractor = members[0].extractor
        vocabulary = fit_vlad(sets, metric=_metric(extractor), extractor=extractor, fit=self.fit)
        _LOG.info(
            "fitted a %d-centre vocabulary on %d keyframes of %s",
            self.fit.clusters,
            len(sets),
            members[0].name,
        )
        if path is not None:
            vocabulary.save(path)
        return vocabulary

    def _path(self, members: Sequence[DescriptorCache], sets: Sequence[np.ndarray]) -> Path | None:
        """Return the cache file of a pool's own vocabulary: keyed by its descriptors and the fit."""
        if self.cache_dir is None:
            return None
        digest = hashlib.sha1(repr(sorted(asdict(self.fit).items())).encode())
        for d in sets:
            digest.update(np.ascontiguousarray(d).tobytes())
        return (
            Path(self.cache_dir)
            / f"vocab-{members[0].name}-{members[0].extractor}-{digest.hexdigest()[:12]}.npz"
        )

    def record(self) -> dict[str, Any]:
        """Return what a checkpoint records of the vocabularies: the fit, the draw and each pool's choice."""
        return {"fit": asdict(self.fit), "probability": self.probability, "pools": dict(self.chosen)}
