"""The verification flags of ``loopgnn evaluate``: the loop rule, the paper pick, RANSAC and the guide."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from loopgnn_ros.core.loop_rule import VERIFIED_SCORES
from loopgnn_ros.core.verify import VerificationConfig

if TYPE_CHECKING:
    from loopgnn_ros.learn.methods.settings import EvalSettings

__all__ = ["add_verification_arguments"]


def add_verification_arguments(parser: argparse.ArgumentParser, defaults: EvalSettings) -> None:
    """Declare which pairs the verifying rows verify, and on how many threads."""
    rule = defaults.rule
    parser.add_argument(
        "--score-threshold",
        type=float,
        default=rule.score_threshold,
        help="online protocol, as the detector node: loopgnn-ransac verifies each keyframe's candidates "
        "whose GNN score is at least this, best first (default %(default)s) ...",
    )
    parser.add_argument(
        "--max-verifications",
        type=int,
        default=rule.max_verifications,
        help="... at most this many per keyframe, followed loops included (0 = no limit; "
        "default %(default)s)",
    )
    parser.add_argument(
        "--stop-after-accepted",
        type=int,
        default=rule.stop_after_accepted,
        help="online protocol, as the node: stop verifying a keyframe's candidates once this many became "
        "loop closures; the rest stay unverified (0 = verify all; default %(default)s)",
    )
    parser.add_argument(
        "--score-quantile",
        type=float,
        default=rule.score_quantile,
        help="online protocol (the node's rule): also verify pairs among this best fraction of every "
        "GNN score seen so far, the paper's top 0.5 %% made causal (0 = off; default %(default)s)",
    )
    parser.add_argument(
        "--verified-score",
        choices=VERIFIED_SCORES,
        default=rule.verified_score,
        help="how a verified pair ranks (both protocols, and the node): 1 + inlier ratio (the paper's), "
        "1 + its GNN score (RANSAC only gates) or 1 + their weighted mean (fused, --gnn-weight); "
        "rejected pairs score 0 (default %(default)s)",
    )
    parser.add_argument(
        "--gnn-weight",
        type=float,
        default=rule.gnn_weight,
        help="weight of the GNN score in the fused verified score, 1 + (1 - w) inlier ratio + w score "
        "(default %(default)s)",
    )
    parser.add_argument(
        "--min-verified-score",
        type=float,
        default=rule.min_verified_score,
        help="the node's accept rule (closure columns): a RANSAC-accepted pair is published when its "
        "verified score is at least this (default %(default)s)",
    )
    parser.add_argument(
        "--max-rotation-deg",
        type=float,
        default=rule.max_rotation_deg,
        help="... and its estimated rotation at most this (0 = no limit; default %(default)s)",
    )
    parser.add_argument(
        "--verification-threads",
        type=int,
        default=defaults.verification_threads,
        help="threads the xfeat-ransac and loopgnn-ransac rows verify on (same outcome; the time column "
        "is then wall time on that many threads)",
    )
    _add_paper_pick_arguments(parser, defaults)
    _add_verify_arguments(parser)
    _add_sequence_arguments(parser, defaults)


def _add_paper_pick_arguments(parser: argparse.ArgumentParser, defaults: EvalSettings) -> None:
    """Declare which pairs loopgnn-ransac verifies under the paper protocol."""
    parser.add_argument(
        "--ransac-fraction",
        type=float,
        default=defaults.ransac_fraction,
        help="paper protocol: loopgnn-ransac verifies this fraction of all scored pairs, best first "
        "(the paper's; default %(default)s) ...",
    )
    parser.add_argument(
        "--ransac-threshold",
        type=float,
        default=defaults.ransac_threshold,
        help="... and every pair whose GNN score is above this (default %(default)s) ...",
    )
    parser.add_argument(
        "--ransac-budget",
        type=float,
        default=defaults.ransac_budget,
        help="... and every pair following a confirmed loop, these two while at most this fraction of the "
        "scored pairs is verified in all, the top fraction included (0 = no limit; default %(default)s) ...",
    )
    parser.add_argument(
        "--ransac-running-budget",
        type=float,
        default=defaults.ransac_running_budget,
        help="... and at most this fraction of the pairs of the keyframes visited so far (0 = no limit; "
        "default %(default)s)",
    )


def _add_verify_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the verification settings (core.verify.VerificationConfig) the evaluation exposes."""
    verification = VerificationConfig()
    parser.add_argument(
        "--verify-keypoints",
        type=int,
        default=verification.max_keypoints,
        help="match only each image's this many highest-scoring keypoints in verification "
        "(0 = all; default %(default)s)",
    )
    parser.add_argument(
        "--verify-ratio-iterations",
        action=argparse.BooleanOptionalAction,
        default=verification.ratio_iterations,
        help="cap RANSAC iterations at what a pair at the accepting inlier ratio needs (default %(default)s)",
    )


def _add_sequence_arguments(parser: argparse.ArgumentParser, defaults: EvalSettings) -> None:
    """Declare which pairs loopgnn-ransac verifies because they continue a loop (the sequence guide)."""
    guide = defaults.sequence
    parser.add_argument(
        "--sequence-depth",
        type=int,
        default=guide.depth,
        help="loopgnn-ransac also verifies pairs continuing a loop it accepted for one of the last this "
        "many keyframes (0 = the paper's top-N only)",
    )
    parser.add_argument(
        "--sequence-width",
        type=int,
        default=guide.width,
        help="... whose match is within this many keyframes of that loop's match",
    )
    parser.add_argument(
        "--sequence-min-inlier-ratio",
        type=float,
        default=guide.min_inlier_ratio,
        help="... if that loop was accepted with at least this inlier ratio",
    )
    parser.add_argument(
        "--sequence-rank-width",
        type=int,
        default=guide.rank_width,
        help="loopgnn-ransac (both protocols, and the node) ranks an unverified pair within this many "
        "keyframes of a match RANSAC confirmed for the same query at that inlier ratio just below it "
        "(0 = unverified pairs keep their GNN score)",
    )
    parser.add_argument(
        "--sequence-rank-step",
        type=float,
        default=guide.rank_step,
        help="... lower by this per keyframe apart",
    )
