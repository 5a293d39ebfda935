"""What the network tests share: a small LoopGNN architecture and one seeded torch thread per test."""

import pytest
import torch

from loopgnn_ros.core.model import ModelConfig

SMALL = ModelConfig(
    descriptor_dim=16, n_clusters=8, node_dim=32, edge_dim=8, depth=2, heads=4, head_hidden=16
)


@pytest.fixture(autouse=True)
def one_seeded_thread() -> None:
    """Run each test on one torch thread from seed 0."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
