"""gtsam pose graph of keyframes with loop closures, an outlier guard and an SQLite log of its inputs.

Modules: ``graph`` (:class:`PoseGraph`), ``isam`` (iSAM2 updates and their rollback), ``config`` (settings),
``noise`` (gtsam factors and noise models), ``gnc`` (outlier guard), ``scale`` (triangulated loop scale),
``store`` (persistence), ``results`` (what the graph reports) and ``errors``.
"""

from __future__ import annotations

from loopgnn_ros.core.posegraph.config import OUTLIER_GUARDS, ROBUST_KERNELS, PoseGraphConfig
from loopgnn_ros.core.posegraph.errors import InvalidInputError, PoseGraphStoreError
from loopgnn_ros.core.posegraph.graph import PoseGraph
from loopgnn_ros.core.posegraph.results import LoopEdge, LoopForm, LoopOutcome, PoseGraphStats
from loopgnn_ros.core.posegraph.scale import triangulate_loop_scale
from loopgnn_ros.core.posegraph.store import PoseGraphStore
from loopgnn_ros.core.posegraph.tum import write_tum

__all__ = [
    "OUTLIER_GUARDS",
    "ROBUST_KERNELS",
    "InvalidInputError",
    "LoopEdge",
    "LoopForm",
    "LoopOutcome",
    "PoseGraph",
    "PoseGraphConfig",
    "PoseGraphStats",
    "PoseGraphStore",
    "PoseGraphStoreError",
    "triangulate_loop_scale",
    "write_tum",
]
