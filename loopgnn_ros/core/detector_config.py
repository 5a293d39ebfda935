"""The loop detector's settings, mirrored one-to-one as the detector node's ROS parameters and YAML."""

from __future__ import annotations

from dataclasses import dataclass, field

from loopgnn_ros.core.features import BACKENDS, EXTRACTOR_NAMES, check_backend
from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.loop_rule import VERIFIED_SCORES, LoopRule
from loopgnn_ros.core.scoring import SCORER_NAMES
from loopgnn_ros.core.sequence_guide import SequenceGuideConfig
from loopgnn_ros.core.settings import setting, validate
from loopgnn_ros.core.verify import VerificationConfig
from loopgnn_ros.core.vocabulary_adaptation import VocabularyConfig

__all__ = ["DetectorConfig"]


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of the loop detector (mirrored one-to-one as ROS parameters and YAML).

    Attributes:
        extractor: local feature extractor name.
        extractor_backend: runtime of XFeat's network: ``auto`` (ONNX Runtime when the shipped ``xfeat.onnx``
            matches the torch weights, else torch with a warning), ``torch`` or ``onnxruntime`` (an error
            when it cannot run). Same keypoints, descriptors within ~5e-6 (README "Performance").
        max_keypoints: keypoints per image.
        image_width, image_height: size of the prepared images the features are extracted from; one of them
            0 takes that side from the camera's aspect ratio (`loopgnn_ros.core.image.prepared_size`).
        retrieval: VLAD neighbourhood settings.
        verification: mutual matching and RANSAC settings.
        scorer: ``loopgnn`` | ``pair-netvlad`` | ``xfeat-ransac`` | ``vlad``.
        scorer_backend: runtime of a network's clique scores, as ``extractor_backend`` (the ``.onnx`` beside
            the checkpoint, exported from it). The same scores within 2e-7 (README "Performance").
        score_threshold: candidates scoring at least this are verified, best first ...
        max_verifications: ... at most this many per keyframe, followed loops included (0 = no limit).
        stop_after_accepted: stop verifying them, best first, once this many became loops (0 = verify all).
        verified_score: how a verified pair ranks and what ``min_verified_score`` applies to: the
            paper's ``inlier-ratio``, the ``clique`` score or ``fused`` (weighted by ``gnn_weight``).
        gnn_weight: weight of the clique score in the ``fused`` verified score.
        min_verified_score: a RANSAC-accepted candidate becomes a loop closure only if its verified
            score reaches this (the node's accept rule; 0 = every RANSAC-accepted one).
        score_quantile: also verify candidates among this best fraction of every score seen so far
            (:class:`~loopgnn_ros.core.score_quantile.ScoreQuantile`; 0 = off).
        accept_unverified: report scores without verifying (vlad / pair-netvlad rows in evaluation).
        max_rotation_deg: reject verified loops whose estimated relative rotation exceeds this (the
            ground-truth loop definition allows 30°); 0 = no limit.
        max_closures: keep at most this many accepted loops per keyframe, those with the most RANSAC
            inliers (the nearest views); 0 = keep all. Bounded by default (3) so that a revisit seen
            from many neighbouring keyframes does not flood the pose graph; a bound, not a tuned value.
        sequence: which candidates below ``score_threshold`` are verified anyway because they continue
            a loop confirmed for one of the last keyframes (``sequence.depth = 0`` turns it off).
        verification_threads: verify a keyframe's candidates on this many threads, each pair's matching and
            geometry on one (NumPy's product and OpenCV's estimator release the GIL); the outcome does not
            depend on it, only the latency. 2 by default: on two cores the live node keeps up with more
            keyframes that way (README "Performance").
        vocabulary: live adaptation of the VLAD vocabulary to the scene
            (:mod:`loopgnn_ros.core.vocabulary_adaptation`; off by default).
    """

    extractor: str = setting("xfeat", "local feature extractor", choices=EXTRACTOR_NAMES)
    extractor_backend: str = setting(
        "auto", "runtime of the XFeat network (auto: onnxruntime if its .onnx is there)", choices=BACKENDS
    )
    max_keypoints: int = setting(2048, "keypoints per image", low=16, high=16384)
    image_width: int = setting(
        512, "width images are resized to before extraction (px; 0 = from the aspect ratio)", low=0, high=4096
    )
    image_height: int = setting(
        512,
        "height images are resized to before extraction (px; 0 = from the aspect ratio)",
        low=0,
        high=4096,
    )
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    scorer: str = setting("loopgnn", "clique scorer", choices=SCORER_NAMES)
    scorer_backend: str = setting(
        "auto", "runtime of the clique network (auto: onnxruntime if its .onnx is there)", choices=BACKENDS
    )
    score_threshold: float = setting(
        LoopRule.score_threshold, "candidates scoring at least this are verified", low=0.0
    )
    max_verifications: int = setting(
        LoopRule.max_verifications,
        "most candidates verified per keyframe, followed loops included (0 = no limit)",
        low=0,
        high=10000,
    )
    stop_after_accepted: int = setting(
        LoopRule.stop_after_accepted,
        "stop verifying a keyframe's candidates once this many became loops (0 = verify all)",
        low=0,
        high=10000,
    )
    verified_score: str = setting(
        LoopRule.verified_score, "how a verified candidate scores", choices=VERIFIED_SCORES
    )
    gnn_weight: float = setting(
        LoopRule.gnn_weight, "weight of the GNN score in the fused verified score", low=0.0, high=1.0
    )
    min_verified_score: float = setting(
        LoopRule.min_verified_score,
        "verified score a RANSAC-accepted candidate needs to become a loop closure",
        low=0.0,
        high=2.0,
    )
    score_quantile: float = setting(
        LoopRule.score_quantile,
        "also verify candidates in this best fraction of all scores seen so far (0 = off)",
        low=0.0,
        high=0.5,
    )
    accept_unverified: bool = setting(False, "report scores without verification (evaluation only)")
    max_rotation_deg: float = setting(
        0.0, "reject loops whose estimated rotation exceeds this (deg; 0 = no limit)", low=0.0, high=180.0
    )
    max_closures: int = setting(
        3, "accepted loops kept per keyframe, most inliers first (0 = all)", low=0, high=10000
    )
    sequence: SequenceGuideConfig = field(default_factory=SequenceGuideConfig)
    verification_threads: int = setting(
        2, "threads verifying a keyframe's candidates (same result, less latency)", low=1, high=64
    )
    vocabulary: VocabularyConfig = field(default_factory=VocabularyConfig)

    def __post_init__(self) -> None:
        validate(self)
        check_backend(self.extractor, self.extractor_backend)
        sides = (self.image_width, self.image_height)
        if not any(sides) or any(0 < side < 32 for side in sides):
            raise ValueError(f"image_width and image_height must be >= 32, one of them may be 0: got {sides}")

    @property
    def rule(self) -> LoopRule:
        """Return the loop rule these settings define (shared with ``loopgnn evaluate``)."""
        return LoopRule(
            score_threshold=self.score_threshold,
            max_verifications=self.max_verifications,
            stop_after_accepted=self.stop_after_accepted,
            verified_score=self.verified_score,
            gnn_weight=self.gnn_weight,
            min_verified_score=self.min_verified_score,
            max_rotation_deg=self.max_rotation_deg,
            score_quantile=self.score_quantile,
        )
