"""The clique network through ONNX Runtime: the shipped exports, export round trips, stale files, backends."""

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from model_fixtures import SMALL, one_seeded_thread  # noqa: F401 - the autouse fixture

from loopgnn_ros.core.model import LoopGNN, load_scorer, save_checkpoint, shipped_checkpoint_path
from loopgnn_ros.core.model.gat import GATStack
from loopgnn_ros.core.model.gnn_onnx import (
    METADATA_CHECKPOINT_SHA,
    export_gnn_onnx,
    gnn_onnx_path,
    resolve_query_scores,
)
from loopgnn_ros.core.model.scorer import CHECKPOINT_NAMES
from loopgnn_ros.core.onnx_session import OnnxUnavailableError


def _cliques(rng: np.random.Generator, sizes: tuple[int, ...], dim: int) -> tuple[list, list]:
    embeddings, similarities = [], []
    for m in sizes:
        sim = rng.uniform(-0.2, 1.0, (m, m)).astype(np.float32)
        sim = (sim + sim.T) / 2
        np.fill_diagonal(sim, 1.0)
        embeddings.append(rng.standard_normal((m, dim)).astype(np.float32))
        similarities.append(sim)
    return embeddings, similarities


def _checkpoint(tmp_path: Path) -> Path:
    model = LoopGNN(SMALL)
    for layer in model.gnn.layers:
        torch.nn.init.constant_(layer.gate, 0.7)  # message passing switched on
    path = tmp_path / "small.pt"
    save_checkpoint(path, model)
    return path


@pytest.mark.parametrize("name", CHECKPOINT_NAMES)
def test_every_shipped_checkpoint_has_its_export_and_scores_as_torch(name: str) -> None:
    onnx = load_scorer(shipped_checkpoint_path(name))
    plain = load_scorer(shipped_checkpoint_path(name), backend="torch")
    assert (onnx.backend, plain.backend) == ("onnxruntime", "torch")
    assert gnn_onnx_path(shipped_checkpoint_path(name)).stat().st_size < 3_000_000
    rng = np.random.default_rng(1)
    embeddings, similarities = _cliques(rng, (101,), 256)
    np.testing.assert_allclose(
        onnx.score(embeddings[0], similarities[0]), plain.score(embeddings[0], similarities[0]), atol=1e-6
    )
    embeddings, similarities = _cliques(rng, (12, 3, 40), 256)  # a padded batch
    for a, b in zip(
        onnx.score_batch(embeddings, similarities), plain.score_batch(embeddings, similarities), strict=True
    ):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_an_export_round_trips_with_padding_and_any_clique_size(tmp_path: Path) -> None:
    path = _checkpoint(tmp_path)
    assert load_scorer(path, backend="torch").backend == "torch"
    report = export_gnn_onnx(path)
    assert report.path == tmp_path / "small.onnx" and report.max_abs_diff < 1e-5
    onnx, plain = load_scorer(path, backend="onnxruntime"), load_scorer(path, backend="torch")
    assert onnx.backend == "onnxruntime"
    rng = np.random.default_rng(2)
    for sizes in ((2,), (5, 9), (33, 1, 17)):
        embeddings, similarities = _cliques(rng, sizes, SMALL.node_dim)
        got = onnx.score_batch(embeddings, similarities)
        want = plain.score_batch(embeddings, similarities)
        for a, b, m in zip(got, want, sizes, strict=True):
            assert a.shape == b.shape == (m - 1,)
            np.testing.assert_allclose(a, b, atol=1e-5)
            assert a.size < 2 or np.ptp(a) > 0  # real scores, not a constant


def test_the_command_exports_a_checkpoint_beside_it(tmp_path: Path) -> None:
    from loopgnn_ros.cli import main

    path = _checkpoint(tmp_path)
    assert main(["export-onnx", "--checkpoint", str(path)]) == 0
    assert (tmp_path / "small.onnx").is_file() and load_scorer(
        path, backend="onnxruntime"
    ).backend == "onnxruntime"


def test_a_stale_or_missing_export_is_refused(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = _checkpoint(tmp_path)
    with pytest.raises(OnnxUnavailableError, match=r"no clique network ONNX file.*export-onnx --checkpoint"):
        load_scorer(path, backend="onnxruntime")
    export_gnn_onnx(path)
    save_checkpoint(path, LoopGNN(SMALL))  # other weights under the same name: the export is stale
    with pytest.raises(OnnxUnavailableError, match="exported from another checkpoint"):
        load_scorer(path, backend="onnxruntime")
    with caplog.at_level(logging.WARNING):
        fallback = load_scorer(path)  # auto: torch, with a warning naming the fix
    assert fallback.backend == "torch"
    assert "export-onnx --checkpoint" in caplog.text
    other = tmp_path / "other.pt"
    shutil.copy(shipped_checkpoint_path("pair-netvlad"), other)
    shutil.copy(gnn_onnx_path(shipped_checkpoint_path("loopgnn")), gnn_onnx_path(other))  # another's file
    with pytest.raises(OnnxUnavailableError, match="another checkpoint"):
        load_scorer(other, backend="onnxruntime")


def test_backend_rules(tmp_path: Path) -> None:
    path = shipped_checkpoint_path("loopgnn")
    assert resolve_query_scores("torch", "cpu", path) is None
    assert resolve_query_scores("auto", "cuda", path) is None  # torch is meant on a GPU
    with pytest.raises(ValueError, match="CPU only"):
        resolve_query_scores("onnxruntime", "cuda", path)
    with pytest.raises(ValueError, match="'tensorrt' is not one of"):
        resolve_query_scores("tensorrt", "cpu", path)
    session = resolve_query_scores("auto", "cpu", path)
    assert session is not None
    recorded = session.session.get_modelmeta().custom_metadata_map[METADATA_CHECKPOINT_SHA]
    assert len(recorded) == 64


def test_the_stack_computes_all_layers_edge_terms_at_once_as_each_layer_would() -> None:
    stack = GATStack(depth=3, dim=32, edge_dim=8, heads=4, dropout=0.0).eval()
    with torch.no_grad():
        for layer in stack.layers:
            layer.gate.fill_(0.5)
        x, edges = torch.randn(2, 7, 32), torch.rand(2, 7, 7, 8)
        mask = torch.ones(2, 7, dtype=torch.bool)
        mask[1, 5:] = False
        chained = x
        for layer in stack.layers:
            chained = layer(chained, edges, mask)  # each layer's own edge term
        torch.testing.assert_close(stack(x, edges, mask), chained * mask.unsqueeze(-1), atol=1e-6, rtol=0)
