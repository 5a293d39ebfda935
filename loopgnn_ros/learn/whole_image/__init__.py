"""Whole-image loop-closure baselines of Table I: ``calc`` and ``loopcnn`` (one descriptor per keyframe).

Each model turns ``N x H x W x 3`` uint8 RGB keyframes at :data:`~loopgnn_ros.learn.image_sets.INPUT_SIZE`
into ``N x D`` float32 L2-normalised descriptors compared by cosine (a :class:`Describer`). Checkpoints are
plain dicts of tensors and primitives, loaded with ``torch.load(weights_only=True)``:
``{"model": "calc" | "loopcnn", "config": {...}, "state_dict": {...}, "meta": {...}}`` plus what a model
needs besides its weights (LoopCNN's PCA whitening). ``loopgnn train --model calc|loopcnn`` writes them;
``weights/calc.pt`` and ``weights/loopcnn.pt`` are the shipped ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

__all__ = [
    "WHOLE_IMAGE_MODELS",
    "Describer",
    "load_describer",
    "shipped_whole_image_path",
    "whole_image_similarity",
]

#: the whole-image models and their Table I row names
WHOLE_IMAGE_MODELS = ("calc", "loopcnn")


class Describer(Protocol):
    """A trained whole-image model: keyframes in, L2-normalised descriptors out."""

    name: str
    meta: dict[str, Any]

    def describe(self, images: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Return ``N x D`` L2-normalised descriptors of ``N x H x W x 3`` uint8 RGB images."""
        ...


def whole_image_similarity(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return ``(1 + cosine) / 2`` in ``[0, 1]`` of L2-normalised descriptors, ``[len(a) x len(b)]``.

    The score of a pair in the ``calc`` and ``loopcnn`` rows and of the node's whole-image scorers.
    """
    a64, b64 = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return np.clip((1.0 + a64 @ b64.T) / 2.0, 0.0, 1.0)


def shipped_whole_image_path(model: str) -> Path:
    """Return ``loopgnn_ros/weights/<model>.pt`` (it may not exist).

    Raises:
        ValueError: if ``model`` is not one of :data:`WHOLE_IMAGE_MODELS`.
    """
    if model not in WHOLE_IMAGE_MODELS:
        choices = ", ".join(WHOLE_IMAGE_MODELS)
        raise ValueError(f"unknown whole-image model {model!r}: choose one of {choices}")
    return Path(__file__).resolve().parents[2] / "weights" / f"{model}.pt"


def load_describer(path: Path, *, device: str = "cpu") -> Describer:
    """Load a ``calc`` or ``loopcnn`` checkpoint (``weights_only=True``).

    Raises:
        ValueError: if the file is not a whole-image checkpoint.
        OSError: if it cannot be read.
    """
    import torch

    try:
        checkpoint = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # the weights-only unpickler raises many types on damaged files
        raise ValueError(f"{path} is not a readable checkpoint: {exc}") from exc
    model = checkpoint.get("model") if isinstance(checkpoint, dict) else None
    if model == "calc":
        from loopgnn_ros.learn.whole_image.calc import CalcDescriber

        return CalcDescriber.from_checkpoint(checkpoint, device=device)
    if model == "loopcnn":
        from loopgnn_ros.learn.whole_image.loopcnn import LoopCnnDescriber

        return LoopCnnDescriber.from_checkpoint(checkpoint, device=device)
    raise ValueError(f"{path} is not a calc or loopcnn checkpoint (model {model!r})")
