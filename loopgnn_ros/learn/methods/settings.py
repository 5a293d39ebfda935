"""Settings of one evaluation run, shared by every evaluated method."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from loopgnn_ros.core.features.base import BACKENDS
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.loop_rule import LoopRule
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.verify import VerificationConfig

__all__ = ["PROTOCOLS", "EvalSettings"]

PROTOCOLS = ("online", "paper")


def _node_rule() -> LoopRule:
    """Return the detector's default loop rule (what the node runs with its shipped parameters)."""
    from loopgnn_ros.core.detector import DetectorConfig

    return DetectorConfig().rule


@dataclass(frozen=True)
class EvalSettings:
    """Settings of one evaluation run, shared by all methods.

    Attributes:
        protocol: ``online`` (each keyframe queries its past, through ``LoopDetector``) or ``paper``
            (each keyframe queries all others of its sequence; edge scores averaged over cliques).
        retrieval: VLAD neighbourhood (ratio, floor, cap, recent window).
        verification: matching and RANSAC settings.
        extractor: local features of the VLAD / GNN / RANSAC methods (``bow`` always uses ORB).
        extractor_backend: XFeat's network runtime, ``auto`` | ``torch`` | ``onnxruntime`` (the detector's
            ``extractor_backend``); the feature cache keeps the two runtimes' features apart.
        max_keypoints: keypoints per image.
        vocabulary: VLAD vocabulary path; None = the shipped one of ``extractor``.
        bow_vocabulary: BoW tree path; None = the shipped one, else fitted on the evaluated frames.
        checkpoints: method name -> checkpoint path (None = shipped).
        weights_dir: folder searched before the shipped weights for ``vlad_<extractor>.npz`` and
            ``<model>_<extractor>.pt`` (``<model>.pt`` for xfeat), e.g. for the extractor ablation.
        ransac_fraction: in the paper protocol loopgnn-ransac verifies this fraction of the scored pairs,
            best first (the paper's top 0.5 %) ...
        ransac_threshold: ... plus every pair scoring above this ...
        ransac_budget: ... and the pairs following a confirmed loop (``sequence``), these two within budgets:
            at most this fraction of the scored pairs verified in all, the top fraction's included (0 = no
            limit; the top fraction itself is never cut) ...
        ransac_running_budget: ... and at most this fraction of the pairs of the keyframes visited so far,
            the top fraction counted at its share (0 = no limit), so that early revisits do not spend the
            whole budget. Both chosen on the three validation worlds of README "The loop rule" (the
            highest AP on the worst of them; 20 % makes the ≥ 5x fewer pairs than xfeat-ransac hold by
            construction).
        rule: the detector's loop rule (``core.loop_rule``): which candidates loopgnn-ransac verifies per
            keyframe in the online protocol, and, in both protocols, how a verified pair ranks and which
            pairs the node would publish (the closure columns). Default: the detector's defaults.
        sequence: which confirmed loops guide verification of the next keyframes, in both protocols (the
            detector's sequence-guided verification; ``depth = 0`` verifies the paper's pick only).
        verification_threads: threads the verifying rows (xfeat-ransac, loopgnn-ransac) verify on (the
            detector's ``verification_threads`` in the online protocol): same outcome, less wall time.
        adapt_vocabulary: refit the VLAD vocabulary on the sequence's own keyframes once this many are in
            the map (the detector's ``vocabulary.adapt_after``, at once; paper protocol: fitted on the first
            this many keyframes and used for all); 0 = never.
        allow_fit: fit missing VLAD / BoW vocabularies on the evaluated frames (with a warning).
        device: torch device of learned scorers and extractors.
        progress: show tqdm progress bars.
        cache_dir: where per-sequence feature caches (``.npz``) go; None = memory only.
    """

    protocol: str = "online"
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    extractor: str = "xfeat"
    extractor_backend: str = "auto"
    max_keypoints: int = 2048
    vocabulary: Path | None = None
    bow_vocabulary: Path | None = None
    checkpoints: tuple[tuple[str, Path], ...] = ()
    weights_dir: Path | None = None
    ransac_fraction: float = 0.005
    ransac_threshold: float = 0.9
    ransac_budget: float = 0.2
    ransac_running_budget: float = 0.4
    rule: LoopRule = field(default_factory=_node_rule)
    sequence: SequenceGuideConfig = field(default_factory=SequenceGuideConfig)
    verification_threads: int = 1
    adapt_vocabulary: int = 0
    allow_fit: bool = True
    device: str = "cpu"
    progress: bool = True
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, not {self.protocol!r}")
        if not 0.0 <= self.ransac_fraction <= 1.0:
            raise ValueError(f"ransac_fraction must be in [0, 1], got {self.ransac_fraction}")
        for name in ("ransac_budget", "ransac_running_budget"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.extractor_backend not in BACKENDS:
            raise ValueError(f"extractor_backend must be one of {BACKENDS}, not {self.extractor_backend!r}")
        if self.verification_threads < 1:
            raise ValueError(f"verification_threads must be >= 1, got {self.verification_threads}")
        if self.adapt_vocabulary < 0:
            raise ValueError(f"--adapt-vocabulary must be >= 0, got {self.adapt_vocabulary}")

    def checkpoint(self, name: str) -> Path | None:
        """Return the checkpoint path given for method ``name``, or None."""
        return dict(self.checkpoints).get(name)

    def local_weights(self, filename: str) -> Path | None:
        """Return ``weights_dir / filename`` if that file exists, else None."""
        if self.weights_dir is None:
            return None
        path = Path(self.weights_dir) / filename
        return path if path.is_file() else None
