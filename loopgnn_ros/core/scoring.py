"""Clique scorers: what the :class:`~loopgnn_ros.core.detector.LoopDetector` calls to rank candidates.

A scorer sees one clique at a time: the query keyframe (row 0) and its retrieved candidates, their
node embeddings (if the scorer uses any) and the clique's VLAD cosine similarity matrix. It returns
one score in ``[0, 1]`` per query edge ``(query, candidate_k)``.
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import Features

__all__ = [
    "SCORER_NAMES",
    "CliqueScorer",
    "ImageScorer",
    "VerifyAllScorer",
    "VladScorer",
    "create_scorer",
]

_LOG = logging.getLogger(__name__)

#: scorer names understood by :func:`create_scorer`
SCORER_NAMES = ("loopgnn", "pair-netvlad", "xfeat-ransac", "vlad", "calc", "loopcnn")
_LEARNED = ("loopgnn", "pair-netvlad")
_WHOLE_IMAGE = ("calc", "loopcnn")


@runtime_checkable
class CliqueScorer(Protocol):
    """Score the query edges of a retrieval clique."""

    name: str
    needs_embedding: bool

    def embed(self, features: Features) -> npt.NDArray[np.float32] | None:
        """Return the node embedding of one keyframe (computed once per keyframe and stored)."""
        ...

    def score(
        self, embeddings: npt.NDArray[np.float32] | None, similarity: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]:
        """Return ``[K]`` scores in ``[0, 1]`` of the query edges of a ``K + 1`` clique.

        Args:
            embeddings: ``[K+1 x E]`` node embeddings, row 0 the query, or None.
            similarity: ``[K+1 x K+1]`` VLAD cosine similarity of the clique.
        """
        ...


@runtime_checkable
class ImageScorer(CliqueScorer, Protocol):
    """A scorer whose node embedding is computed from the keyframe's prepared image (calc, loopcnn)."""

    def embed_image(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Return the node embedding of one keyframe from its prepared image."""
        ...


def _check_similarity(similarity: npt.NDArray[np.float32]) -> None:
    if similarity.ndim != 2 or similarity.shape[0] != similarity.shape[1] or similarity.shape[0] < 1:
        raise ValueError(f"similarity must be a square [K+1 x K+1] matrix, got shape {similarity.shape}")


class _SimilarityOnlyScorer:
    """A scorer that reads only the clique's similarity matrix: no node embedding."""

    name: str
    needs_embedding = False

    def embed(self, features: Features) -> npt.NDArray[np.float32] | None:
        """Return None: this scorer uses no node embedding."""
        return None


class VladScorer(_SimilarityOnlyScorer):
    """Score each query edge by its VLAD cosine similarity (the ``vlad`` baseline)."""

    name = "vlad"

    def score(
        self, embeddings: npt.NDArray[np.float32] | None, similarity: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]:
        """Return ``similarity[0, 1:]`` clipped to ``[0, 1]``."""
        _check_similarity(similarity)
        return np.clip(np.asarray(similarity[0, 1:], dtype=np.float32), 0.0, 1.0)


class VerifyAllScorer(_SimilarityOnlyScorer):
    """Score every retrieved pair 1.0 so that all of them are verified (the ``xfeat-ransac`` baseline)."""

    name = "xfeat-ransac"

    def score(
        self, embeddings: npt.NDArray[np.float32] | None, similarity: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]:
        """Return ones for the ``K`` query edges."""
        _check_similarity(similarity)
        return np.ones(similarity.shape[0] - 1, dtype=np.float32)


def create_scorer(
    name: str, checkpoint_path: Path | str | None = None, device: str = "cpu", backend: str = "auto"
) -> CliqueScorer:
    """Create the scorer called ``name``.

    ``loopgnn`` and ``pair-netvlad`` load a checkpoint (``checkpoint_path``, or the shipped one when
    empty), ``calc`` and ``loopcnn`` a whole-image one (:class:`ImageScorer`). When no checkpoint can be
    loaded they fall back, with a logged warning, to ``xfeat-ransac`` scoring (every retrieved pair is
    verified), so a fresh install still works. ``backend`` is where a network's clique scores run
    (:func:`~loopgnn_ros.core.model.gnn_onnx.resolve_query_scores`); the other scorers ignore it.

    Raises:
        ValueError: if ``name`` is not one of :data:`SCORER_NAMES`.
    """
    if name == "vlad":
        return VladScorer()
    if name == "xfeat-ransac":
        return VerifyAllScorer()
    if name in _WHOLE_IMAGE:
        return _whole_image_scorer(name, checkpoint_path, device)
    if name not in _LEARNED:
        raise ValueError(f"unknown scorer {name!r}: choose one of {', '.join(SCORER_NAMES)}")
    try:
        model_scorer = importlib.import_module("loopgnn_ros.core.model.scorer")
    except ImportError as exc:
        _LOG.warning(
            "scorer %r needs loopgnn_ros.core.model.scorer, which cannot be imported (%s): "
            "falling back to xfeat-ransac scoring (every retrieved pair is verified)",
            name,
            exc,
        )
        return VerifyAllScorer()
    path = Path(checkpoint_path) if checkpoint_path else model_scorer.shipped_checkpoint_path(name)
    if not path.is_file():
        _LOG.warning(
            "no %s checkpoint at %s (train one with `loopgnn train` or set the weights path): "
            "falling back to xfeat-ransac scoring (every retrieved pair is verified)",
            name,
            path,
        )
        return VerifyAllScorer()
    loaded: CliqueScorer = model_scorer.load_scorer(path, device=device, backend=backend)
    _LOG.info("loaded %s scorer from %s", loaded.name, path)
    return loaded


def _whole_image_scorer(name: str, checkpoint_path: Path | str | None, device: str) -> CliqueScorer:
    """Return the ``calc`` / ``loopcnn`` scorer of a checkpoint (the shipped one when empty)."""
    from loopgnn_ros.learn.whole_image import shipped_whole_image_path
    from loopgnn_ros.learn.whole_image.scorer import load_whole_image_scorer

    path = Path(checkpoint_path) if checkpoint_path else shipped_whole_image_path(name)
    try:
        scorer = load_whole_image_scorer(path, device=device)
    except (OSError, ValueError) as exc:
        _LOG.warning(
            "cannot load the %s checkpoint %s (%s; train one with `loopgnn train --model %s`): "
            "falling back to xfeat-ransac scoring (every retrieved pair is verified)",
            name,
            path,
            exc,
            name,
        )
        return VerifyAllScorer()
    if scorer.name != name:
        raise ValueError(f"{path} is a {scorer.name} checkpoint, not {name}: give weights_path a {name} one")
    _LOG.info("loaded %s scorer from %s", name, path)
    return scorer
