"""The ``calc`` and ``loopcnn`` clique scorers of the detector node: one whole-image descriptor per keyframe.

A keyframe's descriptor is computed once from its prepared image (resized to the networks' input, as the
``loopgnn evaluate`` rows do) and stored in the map as its node embedding; a query edge scores
:func:`whole_image_similarity` of the two descriptors, the same function the evaluation's rows use.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from loopgnn_ros.core.types import Features
from loopgnn_ros.learn.whole_image import Describer, load_describer, whole_image_similarity

__all__ = ["WholeImageScorer", "load_whole_image_scorer"]


class WholeImageScorer:
    """Score a clique's query edges by the cosine of whole-image descriptors (the node's calc / loopcnn).

    Args:
        describer: the trained model.
    """

    needs_embedding = True

    def __init__(self, describer: Describer) -> None:
        self.describer = describer
        self.name = describer.name

    def embed(self, features: Features) -> npt.NDArray[np.float32] | None:
        """Refuse: a whole-image scorer needs the keyframe's image (:meth:`embed_image`).

        Raises:
            ValueError: always.
        """
        raise ValueError(
            f"scorer {self.name} describes whole images: give the detector the keyframe's prepared image "
            "(LoopDetector.process, or process_features(..., image=))"
        )

    def embed_image(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Return the L2-normalised descriptor of one prepared keyframe image (``H x W x 3`` or ``H x W``)."""
        from loopgnn_ros.learn.image_sets import resize_for_network

        return np.asarray(self.describer.describe(resize_for_network(image)[None])[0], dtype=np.float32)

    def score(
        self, embeddings: npt.NDArray[np.float32] | None, similarity: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.float32]:
        """Return :func:`whole_image_similarity` of the query (row 0) with each candidate.

        Raises:
            ValueError: without embeddings, or when their rows do not match the clique.
        """
        if embeddings is None or embeddings.shape[0] != similarity.shape[0]:
            raise ValueError(f"{self.name} needs one descriptor per clique node")
        return whole_image_similarity(embeddings[:1], embeddings[1:])[0].astype(np.float32)


def load_whole_image_scorer(path: Path, *, device: str = "cpu") -> WholeImageScorer:
    """Load a ``calc`` or ``loopcnn`` checkpoint as a node scorer.

    Raises:
        ValueError: if the file is not a whole-image checkpoint.
        OSError: if it cannot be read.
    """
    return WholeImageScorer(load_describer(path, device=device))
