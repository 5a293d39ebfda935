"""Dense multi-head graph attention over padded cliques, with edge features in the attention.

Shapes: ``B`` cliques, ``M`` nodes per clique (padded), ``H`` node dim, ``E`` edge dim.
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

__all__ = ["EdgeEmbedding", "GATLayer", "GATStack"]


class EdgeEmbedding(nn.Module):
    """Embed a scalar similarity with Gaussian radial basis functions and a linear map."""

    def __init__(self, dim: int = 16, low: float = -0.2, high: float = 1.0) -> None:
        super().__init__()
        self.centers: torch.Tensor
        self.register_buffer("centers", torch.linspace(low, high, dim), persistent=False)
        self.width = (high - low) / max(dim - 1, 1)
        self.proj = nn.Linear(dim, dim)

    def forward(self, similarity: torch.Tensor) -> torch.Tensor:
        """Embed similarities ``[B x M x M]`` into ``[B x M x M x E]``."""
        rbf = torch.exp(-0.5 * ((similarity.unsqueeze(-1) - self.centers) / self.width) ** 2)
        return F.relu(self.proj(rbf))


class GATLayer(nn.Module):
    """One additive-attention GAT layer (edge features in attention and messages).

    Pre-norm with a zero-initialised residual gate (ReZero): a fresh stack is the identity, so training
    starts from the Pair-NetVLAD solution and message passing adds consensus on top.
    """

    def __init__(self, dim: int = 256, edge_dim: int = 16, heads: int = 4, dropout: float = 0.2) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"node dim {dim} must be divisible by the number of heads {heads}")
        self.heads = heads
        self.proj = nn.Linear(dim, dim, bias=False)
        self.att_dst = nn.Parameter(torch.randn(heads, dim // heads) * 0.1)
        self.att_src = nn.Parameter(torch.randn(heads, dim // heads) * 0.1)
        self.att_edge = nn.Linear(edge_dim, heads, bias=False)
        self.edge_value = nn.Linear(edge_dim, dim, bias=False)
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(dim)
        self.gate = nn.Parameter(torch.zeros(1))

    def forward(
        self,
        x: torch.Tensor,
        edges: torch.Tensor,
        mask: torch.Tensor,
        edge_logits: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Update node features ``x [B x M x H]`` given ``edges [B x M x M x E]`` and ``mask [B x M]``.

        ``edge_logits [B x h x M x M]`` is this layer's edge term of the attention, ``att_edge(edges)``,
        when the caller computed it already (:class:`GATStack` does so for all layers in one product).
        Heads lead the attention tensors (``B x h x M(i) x M(j)``) so the softmax runs over contiguous
        memory and both products are batched matrix products (25 % faster than einsum at M = 101).
        """
        b, m, _ = x.shape
        if edge_logits is None:
            edge_logits = F.linear(edges, self.att_edge.weight).permute(0, 3, 1, 2)
        h = self.proj(self.norm(x)).view(b, m, self.heads, -1).transpose(1, 2)  # B x h x M x d
        att = h @ torch.stack([self.att_dst, self.att_src], dim=-1)  # B x h x M x 2
        dst, src = att[..., :1], att[..., 1].unsqueeze(-2)  # B x h x M x 1, B x h x 1 x M
        logits = F.leaky_relu(dst + src + edge_logits, 0.2)
        if not bool(mask.all()):
            logits = logits.masked_fill(~mask[:, None, None, :], float("-inf"))
        attention = self.dropout(torch.softmax(logits, dim=-1))  # B x h x M(i) x M(j)
        # message j -> i is W x_j + U e_ij, so a node learns its similarity profile over the clique;
        # sum_j a_ij U e_ij = U (sum_j a_ij e_ij) keeps memory at B x M x h x E
        messages = (attention @ h).transpose(1, 2)  # B x M x h x d
        edge_sum = attention.transpose(1, 2) @ edges  # B x M x h x E
        u = self.edge_value.weight.view(self.heads, -1, edges.shape[-1])  # h x d x E
        messages = (messages + torch.einsum("bihe,hde->bihd", edge_sum, u)).reshape(b, m, -1)
        return x + self.gate * self.dropout(F.elu(messages))


class GATStack(nn.Module):
    """A chain of ``depth`` GAT layers (``depth = 0`` is the identity)."""

    def __init__(
        self, depth: int = 6, dim: int = 256, edge_dim: int = 16, heads: int = 4, dropout: float = 0.2
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(GATLayer(dim, edge_dim, heads, dropout) for _ in range(depth))

    def forward(self, x: torch.Tensor, edges: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Refine node features ``x [B x M x H]`` over the clique; padded rows are zeroed.

        The edges are the same in every layer, so their attention terms are one product for all layers.
        """
        layers = [cast(GATLayer, layer) for layer in self.layers]
        if layers:
            weight = torch.cat([layer.att_edge.weight for layer in layers])  # (L h) x E
            edge_logits = F.linear(edges, weight).permute(0, 3, 1, 2).contiguous()  # B x (L h) x M x M
            for i, layer in enumerate(layers):
                x = layer(x, edges, mask, edge_logits[:, i * layer.heads : (i + 1) * layer.heads])
        return x * mask.unsqueeze(-1).to(x.dtype)
