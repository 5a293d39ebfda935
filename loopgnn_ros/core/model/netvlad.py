"""NetVLAD aggregation of keypoint descriptors and the node encoder built on it.

Shapes: ``B`` images, ``N`` keypoints per image (padded), ``D`` descriptor dim, ``C`` clusters.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

__all__ = ["NetVLAD", "NodeEncoder"]


class NetVLAD(nn.Module):
    """Soft-assignment VLAD over a padded set of local descriptors."""

    def __init__(self, n_clusters: int = 64, dim: int = 64, alpha: float = 30.0) -> None:
        super().__init__()
        self.n_clusters = n_clusters
        self.dim = dim
        self.alpha = alpha
        self.assign = nn.Linear(dim, n_clusters)
        self.centroids = nn.Parameter(torch.randn(n_clusters, dim) / dim**0.5)
        self._init_assignment()

    @property
    def out_dim(self) -> int:
        """Return the output dimension ``C * D``."""
        return self.n_clusters * self.dim

    def _init_assignment(self) -> None:
        c = self.centroids.detach()
        with torch.no_grad():
            self.assign.weight.copy_(2.0 * self.alpha * c)
            self.assign.bias.copy_(-self.alpha * (c * c).sum(-1))

    def init_from_centers(self, centers: npt.NDArray[np.float32]) -> None:
        """Initialise centroids and soft assignment from VLAD vocabulary centres ``[C x D]``.

        Raises:
            ValueError: if ``centers`` is not ``[n_clusters x dim]``.
        """
        arr = np.asarray(centers, dtype=np.float32)
        if arr.shape != (self.n_clusters, self.dim):
            raise ValueError(
                f"vocabulary centres have shape {arr.shape}, NetVLAD expects ({self.n_clusters}, {self.dim})"
            )
        with torch.no_grad():
            self.centroids.copy_(torch.from_numpy(arr))
        self._init_assignment()

    def forward(self, descriptors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Aggregate descriptors ``[B x N x D]`` with valid-keypoint ``mask [B x N]`` into ``[B x C*D]``."""
        descriptors = descriptors.masked_fill(~mask.unsqueeze(-1), 0.0)
        weights = F.softmax(self.assign(descriptors), dim=-1) * mask.unsqueeze(-1).to(descriptors.dtype)
        # sum_n a_nk (x_n - c_k) = (A^T X)_k - c_k sum_n a_nk
        vlad = weights.transpose(1, 2) @ descriptors - weights.sum(1).unsqueeze(-1) * self.centroids
        vlad = F.normalize(vlad, dim=-1)
        return F.normalize(vlad.flatten(1), dim=-1)


class NodeEncoder(nn.Module):
    """NetVLAD followed by an MLP projecting to the node feature size."""

    def __init__(
        self,
        n_clusters: int = 64,
        descriptor_dim: int = 64,
        node_dim: int = 256,
        alpha: float = 30.0,
        dropout: float = 0.2,
    ) -> None:
        super().__init__()
        self.netvlad = NetVLAD(n_clusters, descriptor_dim, alpha)
        self.mlp = nn.Sequential(
            nn.Linear(self.netvlad.out_dim, node_dim),
            nn.LayerNorm(node_dim),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(node_dim, node_dim),
        )

    def forward(self, descriptors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Embed descriptors ``[B x N x D]`` with ``mask [B x N]`` into node features ``[B x node_dim]``."""
        return self.mlp(self.netvlad(descriptors, mask))
