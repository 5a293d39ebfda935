"""GnnScorer: the LoopGNN / Pair-NetVLAD network behind the detector's ``CliqueScorer`` protocol."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from loopgnn_ros.core.model.checkpoint import CheckpointInfo, load_checkpoint
from loopgnn_ros.core.model.gnn_onnx import OnnxQueryScores, resolve_query_scores
from loopgnn_ros.core.model.loopgnn import LoopGNN, pad_cliques
from loopgnn_ros.core.types import Features
from loopgnn_ros.core.vlad import descriptor_matrix

__all__ = ["CHECKPOINT_NAMES", "GnnScorer", "load_scorer", "shipped_checkpoint_path"]

#: Names of the checkpoints shipped in ``loopgnn_ros/weights/`` (``loopgnn_nclt``: fine-tuned on NCLT worlds).
CHECKPOINT_NAMES = ("loopgnn", "pair-netvlad", "loopgnn_nclt")

FloatArray = npt.NDArray[np.float32]


def shipped_checkpoint_path(name: str = "loopgnn") -> Path:
    """Return the path of a shipped checkpoint: ``loopgnn_ros/weights/<name>.pt``.

    Raises:
        ValueError: if ``name`` is not one of :data:`CHECKPOINT_NAMES`.
    """
    if name not in CHECKPOINT_NAMES:
        raise ValueError(f"unknown checkpoint {name!r}: choose one of {', '.join(CHECKPOINT_NAMES)}")
    return Path(__file__).resolve().parents[2] / "weights" / f"{name}.pt"


def _descriptor_batch(
    descriptor_sets: Sequence[np.ndarray], dim: int, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    n_max = max(1, *(int(d.shape[0]) for d in descriptor_sets))
    out = np.zeros((len(descriptor_sets), n_max, dim), dtype=np.float32)
    mask = np.zeros((len(descriptor_sets), n_max), dtype=bool)
    for i, raw in enumerate(descriptor_sets):
        desc = descriptor_matrix(raw) if raw.ndim == 2 else raw  # ORB's packed bits -> 256 {0, 1} floats
        if desc.ndim != 2 or (desc.shape[0] and desc.shape[1] != dim):
            raise ValueError(
                f"descriptors of shape {raw.shape} do not fit a network trained on {dim}-D descriptors: "
                "use the extractor the checkpoint was trained with"
            )
        out[i, : desc.shape[0]] = desc
        mask[i, : desc.shape[0]] = True
    return torch.from_numpy(out).to(device), torch.from_numpy(mask).to(device)


class GnnScorer:
    """Score maximum-similarity cliques with a trained LoopGNN (or Pair-NetVLAD) network."""

    needs_embedding: bool = True

    def __init__(
        self,
        model: LoopGNN,
        info: CheckpointInfo,
        device: str = "cpu",
        query_scores: OnnxQueryScores | None = None,
        path: Path | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.info = info
        self.name = info.name
        self.query_scores = query_scores
        #: the checkpoint file the network came from (None when built in memory)
        self.path = path

    @property
    def backend(self) -> str:
        """Return the runtime of the clique scores: ``onnxruntime`` or ``torch``."""
        return "torch" if self.query_scores is None else "onnxruntime"

    @property
    def embedding_dim(self) -> int:
        """Return the node embedding size."""
        return self.model.config.node_dim

    def embed(self, features: Features) -> FloatArray:
        """Return the ``[H]`` node embedding of one keyframe's features."""
        return self.embed_descriptors([np.asarray(features.descriptors)])[0]

    def embed_descriptors(self, descriptor_sets: Sequence[np.ndarray]) -> FloatArray:
        """Return ``[B x H]`` node embeddings of several keyframes' descriptor arrays ``[N_b x D]``.

        Raises:
            ValueError: if descriptors have the wrong dimension or type for this network.
        """
        if not descriptor_sets:
            return np.zeros((0, self.embedding_dim), dtype=np.float32)
        desc, mask = _descriptor_batch(descriptor_sets, self.model.config.descriptor_dim, self.device)
        with torch.inference_mode():
            return self.model.embed(desc, mask).cpu().numpy().astype(np.float32)

    def score(self, embeddings: np.ndarray | None, similarity: np.ndarray) -> FloatArray:
        """Return ``[K]`` query-edge scores for a clique of ``K + 1`` nodes (row 0 the query).

        Raises:
            ValueError: if embeddings are missing or the shapes disagree.
        """
        if embeddings is None:
            raise ValueError(f"{self.name} needs node embeddings: call embed() on every keyframe first")
        return self.score_batch([embeddings], [similarity])[0]

    def score_batch(
        self, embeddings: Sequence[np.ndarray], similarities: Sequence[np.ndarray]
    ) -> list[FloatArray]:
        """Score several cliques at once; returns one ``[K_b]`` array per clique."""
        if not embeddings:
            return []
        x_list = [torch.as_tensor(np.asarray(e, dtype=np.float32), device=self.device) for e in embeddings]
        s_list = [torch.as_tensor(np.asarray(s, dtype=np.float32), device=self.device) for s in similarities]
        for x in x_list:
            if x.ndim != 2 or x.shape[1] != self.embedding_dim:
                raise ValueError(f"embeddings must be [K+1 x {self.embedding_dim}], got {tuple(x.shape)}")
        x, sim, mask = pad_cliques(x_list, s_list)
        if self.query_scores is not None:
            scores = self.query_scores(x.numpy(), sim.numpy(), mask.numpy())
        else:
            with torch.inference_mode():
                scores = self.model.query_scores(x, sim, mask).cpu().numpy().astype(np.float32)
        return [scores[i, : int(e.shape[0]) - 1].copy() for i, e in enumerate(x_list)]


def load_scorer(path: Path, device: str = "cpu", backend: str = "auto") -> GnnScorer:
    """Load a checkpoint into a :class:`GnnScorer` whose clique scores run on ``backend``.

    ``backend`` (``auto`` | ``torch`` | ``onnxruntime``): see
    :func:`~loopgnn_ros.core.model.gnn_onnx.resolve_query_scores` (the export beside the checkpoint).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: if it is not a valid checkpoint.
        ValueError: an unknown backend, or ``onnxruntime`` on a non-CPU device.
        OnnxUnavailableError: ``onnxruntime`` asked for and the export cannot run.
    """
    model, info = load_checkpoint(path, device)
    query_scores = resolve_query_scores(backend, device, Path(path))
    return GnnScorer(model, info, device, query_scores, Path(path))
