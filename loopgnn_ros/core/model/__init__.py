"""LoopGNN network: NetVLAD node encoder, graph attention, edge head, checkpoints and scorer."""

from loopgnn_ros.core.model.checkpoint import (
    CheckpointError,
    CheckpointInfo,
    load_checkpoint,
    save_checkpoint,
)
from loopgnn_ros.core.model.loopgnn import LoopGNN, ModelConfig, PairNetVLAD, pad_cliques
from loopgnn_ros.core.model.scorer import GnnScorer, load_scorer, shipped_checkpoint_path

__all__ = [
    "CheckpointError",
    "CheckpointInfo",
    "GnnScorer",
    "LoopGNN",
    "ModelConfig",
    "PairNetVLAD",
    "load_checkpoint",
    "load_scorer",
    "pad_cliques",
    "save_checkpoint",
    "shipped_checkpoint_path",
]
