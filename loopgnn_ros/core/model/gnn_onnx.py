"""The clique network's query scores through ONNX Runtime: export, the ``.onnx`` beside a checkpoint, checks.

The graph is :meth:`LoopGNN.query_scores` (edge embedding, the GAT layers, the edge head's query row and
its sigmoid) with a dynamic batch and clique size; padded cliques take the masked path, which the export
traces with a padded example. Node embeddings stay in torch (:meth:`GnnScorer.embed_descriptors`).

An export lives beside its checkpoint (``loopgnn.pt`` -> ``loopgnn.onnx``) and records the checkpoint's
SHA-256; a file from another checkpoint is refused. ONNX Runtime runs a 101-node clique in ~60 % of
torch's time on one thread (README "Performance"), the same scores within 2e-7.

Backends (``scorer_backend``): ``torch``; ``onnxruntime`` (an error when it cannot run); ``auto``
(onnxruntime when the file, its checkpoint's SHA and the package are all there, else torch with one warning).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from loopgnn_ros.core.model.loopgnn import LoopGNN
from loopgnn_ros.core.onnx_session import (
    OnnxUnavailableError,
    fall_back,
    memoised_sha256,
    open_session,
    record_metadata,
    wants_onnxruntime,
)

__all__ = [
    "METADATA_CHECKPOINT_SHA",
    "GnnExportReport",
    "OnnxQueryScores",
    "export_gnn_onnx",
    "gnn_onnx_path",
    "load_query_scores",
    "resolve_query_scores",
]


#: metadata key of the ``.onnx`` holding the SHA-256 of the checkpoint it was exported from
METADATA_CHECKPOINT_SHA = "loopgnn.checkpoint_sha256"
INPUT_NAMES = ("x", "similarity", "mask")
OUTPUT_NAME = "scores"
OPSET = 17


def gnn_onnx_path(checkpoint: Path) -> Path:
    """Return where the ONNX export of ``checkpoint`` lives: beside it, with the suffix ``.onnx``."""
    return Path(checkpoint).with_suffix(".onnx")


class _QueryScores(torch.nn.Module):
    """``LoopGNN.query_scores`` as a module's forward (the exported graph)."""

    def __init__(self, model: LoopGNN) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor, similarity: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.model.query_scores(x, similarity, mask)


class OnnxQueryScores:
    """An ONNX Runtime session computing ``LoopGNN.query_scores`` of ``x``, ``similarity`` and ``mask``."""

    def __init__(self, session: Any, path: Path) -> None:
        self.session = session
        self.path = path

    def __call__(self, x: np.ndarray, similarity: np.ndarray, mask: np.ndarray) -> npt.NDArray[np.float32]:
        """Return the ``[B x M-1]`` query-edge scores (padded candidates score 0)."""
        feeds = {
            "x": np.ascontiguousarray(x, dtype=np.float32),
            "similarity": np.ascontiguousarray(similarity, dtype=np.float32),
            "mask": np.ascontiguousarray(mask, dtype=bool),
        }
        return np.asarray(self.session.run([OUTPUT_NAME], feeds)[0], dtype=np.float32)


@dataclass(frozen=True)
class GnnExportReport:
    """What an export wrote and how closely ONNX Runtime reproduces torch on check cliques.

    Attributes:
        path: the ``.onnx`` written.
        checkpoint_sha256: SHA-256 of the checkpoint, recorded in the file's metadata.
        size_bytes: file size.
        max_abs_diff: largest |ORT - torch| score over a full and a padded batch of random cliques.
    """

    path: Path
    checkpoint_sha256: str
    size_bytes: int
    max_abs_diff: float


def _check_batches(dim: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Return a padded batch (2 cliques of 7 and 4 nodes) and a full one (1 clique of 101 nodes)."""
    rng = np.random.default_rng(0)
    batches = []
    for sizes in ((7, 4), (101,)):
        b, m = len(sizes), max(sizes)
        sim = rng.uniform(-0.2, 1.0, (b, m, m)).astype(np.float32)
        sim = ((sim + sim.transpose(0, 2, 1)) / 2).astype(np.float32)
        mask = np.arange(m)[None, :] < np.asarray(sizes)[:, None]
        batches.append((rng.standard_normal((b, m, dim)).astype(np.float32), sim, mask))
    return batches


def export_gnn_onnx(checkpoint: Path, out: Path | None = None) -> GnnExportReport:
    """Export the query scores of the network in ``checkpoint`` to ``out`` (beside it) and check them in ORT.

    Raises:
        FileNotFoundError: if ``checkpoint`` does not exist.
        CheckpointError: if it is not a valid checkpoint.
        ImportError: the ``onnx`` package is missing (``pip install -r requirements.txt``).
    """
    from loopgnn_ros.core.model.checkpoint import load_checkpoint

    model, _ = load_checkpoint(Path(checkpoint), "cpu")
    net = _QueryScores(model.eval()).eval()
    target = Path(out) if out is not None else gnn_onnx_path(checkpoint)
    sha = memoised_sha256(Path(checkpoint))
    padded = _check_batches(model.config.node_dim)[0]
    axes = {
        "x": {0: "batch", 1: "nodes"},
        "similarity": {0: "batch", 1: "nodes", 2: "nodes"},
        "mask": {0: "batch", 1: "nodes"},
        OUTPUT_NAME: {0: "batch", 1: "candidates"},
    }
    target.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation and tracer notes
        warnings.simplefilter("ignore")
        torch.onnx.export(
            net,
            tuple(torch.from_numpy(a) for a in padded),  # padded: the masked path is traced
            str(target),
            input_names=list(INPUT_NAMES),
            output_names=[OUTPUT_NAME],
            dynamic_axes=axes,
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
    record_metadata(target, {METADATA_CHECKPOINT_SHA: sha, "loopgnn.torch_version": torch.__version__})
    session = load_query_scores(Path(checkpoint), 1, target)
    diff = 0.0
    for x, sim, mask in _check_batches(model.config.node_dim):
        with torch.inference_mode():
            expected = net(torch.from_numpy(x), torch.from_numpy(sim), torch.from_numpy(mask)).numpy()
        diff = max(diff, float(np.abs(session(x, sim, mask) - expected).max()))
    return GnnExportReport(target, sha, target.stat().st_size, diff)


def load_query_scores(checkpoint: Path, num_threads: int, onnx_path: Path | None = None) -> OnnxQueryScores:
    """Return the ORT query scores of ``checkpoint``'s export (beside it), checked against its SHA-256.

    Raises:
        OnnxUnavailableError: no onnxruntime, no or an unloadable file, another graph, another checkpoint.
    """
    path = Path(onnx_path) if onnx_path is not None else gnn_onnx_path(checkpoint)
    how = f"export it with `loopgnn export-onnx --checkpoint {checkpoint}`"
    session = open_session(path, num_threads, "clique network", how)
    inputs = tuple(i.name for i in session.get_inputs())
    outputs = [o.name for o in session.get_outputs()]
    if inputs != INPUT_NAMES or outputs != [OUTPUT_NAME]:
        raise OnnxUnavailableError(f"{path} is not a clique network export (inputs {list(inputs)}): {how}")
    recorded = session.get_modelmeta().custom_metadata_map.get(METADATA_CHECKPOINT_SHA, "")
    sha = memoised_sha256(Path(checkpoint))
    if recorded != sha:
        raise OnnxUnavailableError(
            f"{path} was exported from another checkpoint (sha256 {recorded[:12] or 'not recorded'}, "
            f"{Path(checkpoint).name} is {sha[:12]}): {how}"
        )
    return OnnxQueryScores(session, path)


def resolve_query_scores(requested: str, device: str, checkpoint: Path) -> OnnxQueryScores | None:
    """Return the ORT query scores the ``requested`` backend runs on, or None for torch.

    ``auto`` gives ONNX Runtime on the CPU when the checkpoint's export loads and records its SHA-256, else
    torch with one warning per reason and process (none for a non-CPU device: torch is meant there).

    Raises:
        ValueError: unknown backend, or ``onnxruntime`` asked for on a non-CPU device.
        OnnxUnavailableError: ``onnxruntime`` asked for and it cannot run (the message says why).
    """
    if not wants_onnxruntime("scorer_backend", requested, device):
        return None
    try:
        return load_query_scores(Path(checkpoint), torch.get_num_threads())
    except OnnxUnavailableError as exc:
        fall_back("scorer_backend", requested, str(exc), "the clique network")
        return None
