"""LoopGNN: NetVLAD node features, graph attention over a clique, symmetric edge scores.

``PairNetVLAD`` is the same network without message passing (``depth = 0``).
Shapes: ``B`` cliques, ``M`` nodes (row 0 the query, padded), ``N`` keypoints, ``H`` node dim.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

from loopgnn_ros.core.model.gat import EdgeEmbedding, GATStack
from loopgnn_ros.core.model.netvlad import NodeEncoder

__all__ = ["EdgeHead", "LoopGNN", "ModelConfig", "PairNetVLAD", "pad_cliques"]


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of a LoopGNN network (``depth = 0`` is Pair-NetVLAD).

    With ``appearance = False`` the NetVLAD node features are not fed to the graph: every node starts
    blank (plus the query marker) and the GAT layers learn each node's similarity profile over the
    clique, so the scores come from the clique's consensus structure alone.
    """

    descriptor_dim: int = 64
    n_clusters: int = 64
    node_dim: int = 256
    edge_dim: int = 16
    depth: int = 6
    heads: int = 4
    head_hidden: int = 128
    dropout: float = 0.2
    alpha: float = 30.0
    appearance: bool = True

    @property
    def name(self) -> str:
        """Return the method name: ``loopgnn`` or ``pair-netvlad``."""
        return "loopgnn" if self.depth > 0 else "pair-netvlad"

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able mapping of the fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Build a config from a mapping, ignoring unknown keys.

        Raises:
            ValueError: if a value has the wrong type or is out of range.
        """
        known = {f.name: f.type for f in fields(cls)}
        kwargs = {k: v for k, v in data.items() if k in known}
        try:
            config = cls(**kwargs)
        except TypeError as exc:
            raise ValueError(f"malformed model config {data}: {exc}") from exc
        if config.depth < 0 or config.node_dim <= 0 or config.node_dim % config.heads:
            raise ValueError(f"invalid model config {data}: depth >= 0, node_dim divisible by heads")
        return config


class EdgeHead(nn.Module):
    """Score every node pair from both node features and the edge embedding, symmetrically."""

    def __init__(self, dim: int = 256, edge_dim: int = 16, hidden: int = 128, dropout: float = 0.2) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(3 * dim + edge_dim, hidden),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, 1),
        )

    def forward(self, x: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
        """Return logits ``[B x M x M]`` from nodes ``x [B x M x H]`` and ``edges [B x M x M x E]``."""
        return self._score(x.unsqueeze(2), x.unsqueeze(1), edges)

    def query_row(self, x: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
        """Return the logits ``[B x M]`` of row 0 only (the query's edges): M pairs instead of M²."""
        return self._score(x[:, :1].unsqueeze(2), x.unsqueeze(1), edges[:, :1])[:, 0]

    def _score(self, xi: torch.Tensor, xj: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
        xi, xj = torch.broadcast_tensors(xi, xj)
        pair = torch.cat([xi + xj, (xi - xj).abs(), xi * xj, edges], dim=-1)
        return self.mlp(pair).squeeze(-1)


class LoopGNN(nn.Module):
    """NetVLAD node encoder, ``depth`` GAT layers and an edge head over maximum-similarity cliques."""

    def __init__(self, config: ModelConfig = ModelConfig()) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = NodeEncoder(c.n_clusters, c.descriptor_dim, c.node_dim, c.alpha, c.dropout)
        self.edge_embedding = EdgeEmbedding(c.edge_dim)
        self.query_token = nn.Parameter(torch.zeros(c.node_dim))
        self.gnn = GATStack(c.depth, c.node_dim, c.edge_dim, c.heads, c.dropout)
        self.head = EdgeHead(c.node_dim, c.edge_dim, c.head_hidden, c.dropout)

    def embed(self, descriptors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Embed keypoint descriptors ``[B x N x D]`` (``mask [B x N]``) into node features ``[B x H]``."""
        return self.encoder(descriptors, mask)

    def edge_logits(self, x: torch.Tensor, similarity: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Return edge logits ``[B x M x M]`` for node features ``x [B x M x H]``.

        Args:
            x: node features, row 0 of every clique is its query.
            similarity: VLAD cosine similarity ``[B x M x M]``.
            mask: valid nodes ``[B x M]`` (bool).
        """
        nodes, edges = self._propagate(x, similarity, mask)
        return self.head(nodes, edges)

    def query_scores(self, x: torch.Tensor, similarity: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Return query-edge scores ``[B x M-1]`` in ``[0, 1]`` (padded candidates score 0)."""
        nodes, edges = self._propagate(x, similarity, mask)
        scores = torch.sigmoid(self.head.query_row(nodes, edges)[:, 1:])
        return scores * mask[:, 1:].to(scores.dtype)

    def _propagate(
        self, x: torch.Tensor, similarity: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return message-passed node features ``[B x M x H]`` and edge embeddings ``[B x M x M x E]``."""
        edges = self.edge_embedding(similarity)
        if not self.config.appearance:  # similarity-structure only: nodes start blank, learn their profile
            x = torch.zeros_like(x)
        marker = torch.zeros_like(x[..., :1])
        marker[:, 0] = 1.0
        nodes = self.gnn(x + marker * self.query_token, edges, mask) if self.gnn.layers else x
        return nodes, edges


def PairNetVLAD(config: ModelConfig = ModelConfig()) -> LoopGNN:  # noqa: N802 - reads as a class
    """Return the Pair-NetVLAD baseline: LoopGNN without message passing."""
    return LoopGNN(ModelConfig(**{**config.to_dict(), "depth": 0}))


def pad_cliques(
    embeddings: Sequence[torch.Tensor], similarities: Sequence[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pad cliques of different sizes into a batch.

    Args:
        embeddings: per clique ``[M_b x H]`` node features (row 0 the query).
        similarities: per clique ``[M_b x M_b]`` similarities.

    Returns:
        ``x [B x M x H]``, ``similarity [B x M x M]``, ``mask [B x M]`` (bool).

    Raises:
        ValueError: if the lists differ in length or a clique's shapes disagree.
    """
    if len(embeddings) != len(similarities) or not embeddings:
        raise ValueError("pad_cliques needs the same, non-zero number of embeddings and similarities")
    sizes = [int(e.shape[0]) for e in embeddings]
    for e, s in zip(embeddings, similarities, strict=True):
        if s.shape != (e.shape[0], e.shape[0]):
            raise ValueError(f"similarity {tuple(s.shape)} does not match {e.shape[0]} clique nodes")
    b, m, h = len(sizes), max(sizes), int(embeddings[0].shape[1])
    ref = embeddings[0]
    x = ref.new_zeros((b, m, h))
    sim = ref.new_zeros((b, m, m))
    mask = torch.zeros((b, m), dtype=torch.bool, device=ref.device)
    for i, (e, s) in enumerate(zip(embeddings, similarities, strict=True)):
        n = sizes[i]
        x[i, :n] = e
        sim[i, :n, :n] = s.to(ref.dtype)
        mask[i, :n] = True
    return x, sim, mask
