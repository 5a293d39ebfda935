"""The paper's experiments on top of the evaluator: efficiency figure, neighbourhood and extractor tables."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from loopgnn_ros.learn.evaluate import pair_metrics
from loopgnn_ros.learn.methods import Method, create_method
from loopgnn_ros.learn.methods.gnn import GnnMethod, GnnRansacMethod
from loopgnn_ros.learn.methods.sequence_data import SequenceData
from loopgnn_ros.learn.methods.vlad import VladMethod

__all__ = [
    "EXPERIMENTS",
    "NEIGHBOURHOOD_RATIOS",
    "TOP_N_ONLY",
    "efficiency_curve",
    "efficiency_grid",
    "experiment_methods",
]

_LOG = logging.getLogger(__name__)

EXPERIMENTS = ("efficiency", "neighbourhood", "extractor")

#: the paper's neighbourhood ablation (Table IV)
NEIGHBOURHOOD_RATIOS = (0.005, 0.01, 0.015)


def experiment_methods(name: str) -> list[Method]:
    """Return the rows an experiment evaluates.

    Raises:
        ValueError: unknown experiment.
    """
    if name == "efficiency":
        return [create_method("xfeat-ransac"), create_method("loopgnn"), create_method("loopgnn-ransac")]
    if name == "neighbourhood":
        return [
            GnnMethod("loopgnn", retrieval_ratio=r, name=f"loopgnn@{100 * r:g}%")
            for r in NEIGHBOURHOOD_RATIOS
        ]
    if name == "extractor":
        from loopgnn_ros.core.features import EXTRACTOR_NAMES

        rows: list[Method] = []
        for ext in EXTRACTOR_NAMES:
            rows.append(VladMethod(extractor=ext, name=f"vlad[{ext}]"))
            rows += [
                GnnMethod(model, extractor=ext, name=f"{model}[{ext}]")
                for model in ("pair-netvlad", "loopgnn")
            ]
        return rows
    raise ValueError(f"unknown experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")


def efficiency_grid(n_pairs: int, points: int = 12) -> list[int]:
    """Return increasing top-N values from about 10 to ``n_pairs`` (log spaced)."""
    if n_pairs <= 0:
        return []
    start = min(10, n_pairs)
    grid = np.unique(np.round(np.geomspace(start, n_pairs, points)).astype(int))
    return [int(n) for n in grid]


#: key of the paper's top-N-only curve in :func:`efficiency_curve` when sequence guidance is on
TOP_N_ONLY = "loopgnn-ransac (top-N only)"
_POINT_KEYS = ("pairs_verified", "ap", "mr", "ap_all", "mr_all")


def efficiency_curve(data: SequenceData, points: int = 12) -> dict[str, Any]:
    """Return AP/MR of loopgnn-ransac verifying its top-N pairs for a range of N, and xfeat-ransac's point.

    ``loopgnn-ransac`` follows the settings (with sequence guidance its verified count exceeds N); when
    guidance is on, the paper's top-N-only curve is added under :data:`TOP_N_ONLY`. Verifications are
    cached per pair, so pairs xfeat-ransac already verified are not verified again.
    """
    base = GnnMethod("loopgnn").run(data)
    variants = {"loopgnn-ransac": True}
    if data.settings.sequence.enabled:
        variants[TOP_N_ONLY] = False
    out: dict[str, Any] = {}
    for key, guided in variants.items():
        out[key] = []
        for n in efficiency_grid(len(base), points):
            run = pair_metrics(data, GnnRansacMethod(top_n=n, guided=guided).run(data), verifies=True)
            out[key].append({"top_n": n, **{k: run.metrics[k] for k in _POINT_KEYS}})
    reference = None
    try:
        ref = pair_metrics(data, create_method("xfeat-ransac").run(data), verifies=True)
        reference = {k: ref.metrics[k] for k in _POINT_KEYS}
    except Exception as exc:  # the curve is still useful without its reference point
        _LOG.error("efficiency: xfeat-ransac reference failed: %s", exc)
    out["xfeat-ransac"] = reference
    return out
