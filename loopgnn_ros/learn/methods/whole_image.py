"""Whole-image rows: ``calc`` and ``loopcnn`` score pairs by the cosine of one descriptor per keyframe.

As in the paper ("across all experiments, we first retrieve the top-1 % neighborhoods by comparing global
VLAD descriptors"), the candidates are the VLAD-retrieved neighbourhoods every learned row scores (size,
recent window, past-only in the online protocol); a pair scores ``(1 + cosine) / 2``. Descriptors are
computed once per sequence from its prepared keyframes.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from loopgnn_ros.learn.methods.runners import cliques_to_pairs
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import MethodUnavailableError, SequenceData

__all__ = ["WholeImageMethod", "whole_image_checkpoint"]


def whole_image_checkpoint(data: SequenceData, model: str) -> Path:
    """Return the checkpoint of ``model``: given, else in ``weights_dir``, else the shipped one."""
    from loopgnn_ros.learn.whole_image import shipped_whole_image_path

    given = data.settings.checkpoint(model)
    if given is not None:
        return given
    return data.settings.local_weights(f"{model}.pt") or shipped_whole_image_path(model)


class WholeImageMethod:
    """Rank pairs by the cosine of a whole-image model's descriptors (``calc`` or ``loopcnn``).

    Args:
        model: ``calc`` or ``loopcnn``.
        name: row name, default ``model``.
    """

    verifies = False

    def __init__(self, model: str, *, name: str | None = None) -> None:
        self.model = model
        self.name = name or model

    def _describer(self, data: SequenceData) -> Any:
        from loopgnn_ros.learn.whole_image import load_describer

        path = whole_image_checkpoint(data, self.model)
        key = ("whole-image", str(path))
        if key not in data.memo:
            if not path.is_file():
                raise MethodUnavailableError(
                    f"no {self.model} checkpoint at {path}: train one with "
                    f"`loopgnn train --model {self.model} ...` and pass --{self.model}-checkpoint PATH"
                )
            try:
                data.memo[key] = load_describer(path, device=data.settings.device)
            except (OSError, ValueError) as exc:
                raise MethodUnavailableError(f"cannot load {self.model} from {path}: {exc}") from exc
        return data.memo[key]

    @staticmethod
    def inputs(data: SequenceData) -> np.ndarray:
        """Return ``N x 120 x 160 x 3`` keyframes at the networks' size, decoded once for both rows."""
        from loopgnn_ros.learn.image_sets import INPUT_SIZE, resize_for_network

        key = ("whole-image-inputs",)
        if key not in data.memo:
            images = [
                resize_for_network(data.sequence.image(i))
                for i in data.progress(range(len(data)), "whole-image keyframes")
            ]
            w, h = INPUT_SIZE
            data.memo[key] = np.stack(images) if images else np.zeros((0, h, w, 3), dtype=np.uint8)
        result: np.ndarray = data.memo[key]
        return result

    def descriptors(self, data: SequenceData) -> np.ndarray:
        """Return ``N x D`` L2-normalised descriptors of the sequence's keyframes (computed once)."""
        describer = self._describer(data)
        key = ("whole-image-descriptors", self.model, id(describer))
        if key not in data.memo:
            images = self.inputs(data)
            parts = [describer.describe(images[i : i + 64]) for i in range(0, len(images), 64)]
            data.memo[key] = np.concatenate(parts) if parts else np.zeros((0, 1), dtype=np.float32)
        result: np.ndarray = data.memo[key]
        return result

    def run(self, data: SequenceData) -> PairScores:
        """Score the VLAD-retrieved pairs of one sequence."""
        descriptors = self.descriptors(data)
        neighbourhoods = data.vlad_neighbourhoods(data.settings.extractor)
        tic = time.perf_counter()
        from loopgnn_ros.learn.whole_image import whole_image_similarity

        sim = whole_image_similarity(descriptors, descriptors)
        pairs = cliques_to_pairs(data, neighbourhoods, lambda q, c: sim[q, c], self.name)
        pairs.seconds = time.perf_counter() - tic
        return pairs
