"""Save and load LoopGNN checkpoints: tensors plus a JSON config, never pickled code.

A checkpoint is a ``torch.save``'d dict ``{"format", "version", "config", "state_dict"}`` where
``config`` is a JSON string (model config, extractor, vocabulary reference, training meta) and
``state_dict`` holds plain tensors, so it loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "CheckpointInfo",
    "file_sha256",
    "load_checkpoint",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "loopgnn_ros.checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A file is not a readable LoopGNN checkpoint."""


@dataclass(frozen=True)
class CheckpointInfo:
    """What a checkpoint says about itself besides its weights."""

    model: ModelConfig
    extractor: str = "xfeat"
    vocabulary: str = ""
    vocabulary_sha256: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Return the method name (``loopgnn`` or ``pair-netvlad``)."""
        return self.model.name

    def to_json(self) -> str:
        """Return the info as a JSON string."""
        return json.dumps(
            {
                "model": self.model.to_dict(),
                "extractor": self.extractor,
                "vocabulary": self.vocabulary,
                "vocabulary_sha256": self.vocabulary_sha256,
                "meta": self.meta,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str) -> CheckpointInfo:
        """Parse the JSON written by :meth:`to_json`.

        Raises:
            CheckpointError: if the text is not such JSON.
        """
        try:
            data = json.loads(text)
            return cls(
                model=ModelConfig.from_dict(data["model"]),
                extractor=str(data.get("extractor", "xfeat")),
                vocabulary=str(data.get("vocabulary", "")),
                vocabulary_sha256=str(data.get("vocabulary_sha256", "")),
                meta=dict(data.get("meta", {})),
            )
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"checkpoint config is malformed: {exc}") from exc


def file_sha256(path: Path) -> str:
    """Return the hex SHA-256 of a file."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def save_checkpoint(
    path: Path,
    model: LoopGNN,
    *,
    extractor: str = "xfeat",
    vocabulary: str = "",
    vocabulary_sha256: str = "",
    meta: dict[str, Any] | None = None,
    half: bool = False,
) -> CheckpointInfo:
    """Write ``model`` and its description to ``path``; ``half`` stores float tensors as float16.

    Raises:
        ValueError: if ``meta`` is not JSON-serialisable.
    """
    info = CheckpointInfo(model.config, extractor, vocabulary, vocabulary_sha256, dict(meta or {}))
    try:
        config_text = info.to_json()
    except TypeError as exc:
        raise ValueError(f"checkpoint meta must be JSON-serialisable: {exc}") from exc
    state = {}
    for key, tensor in model.state_dict().items():
        value = tensor.detach().cpu().clone()
        state[key] = value.half() if half and value.is_floating_point() else value
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config_text,
        "state_dict": state,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return info


def load_checkpoint(path: Path, device: str = "cpu") -> tuple[LoopGNN, CheckpointInfo]:
    """Load a checkpoint into a :class:`LoopGNN` in eval mode on ``device``.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: if the file is truncated, not a torch file, or not a LoopGNN checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"checkpoint {path} not found: train one with `loopgnn train` or use the shipped one"
        )
    hint = "re-create it with `loopgnn train` (or re-install the package for the shipped weights)"
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # the weights-only unpickler raises many types on damaged files
        raise CheckpointError(
            f"{path} is not a readable checkpoint (truncated or foreign file): {exc}; {hint}"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is a torch file but not a loopgnn_ros checkpoint; {hint}")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')}, "
            f"this code reads {CHECKPOINT_VERSION}; {hint}"
        )
    info = CheckpointInfo.from_json(str(payload.get("config", "")))
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} has no state_dict; {hint}")
    model = LoopGNN(info.model)
    reference = model.state_dict()
    converted = {k: v.to(reference[k].dtype) if k in reference else v for k, v in state.items()}
    try:
        model.load_state_dict(converted, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path} weights do not match its model config: {exc}") from exc
    return model.to(device).eval(), info
