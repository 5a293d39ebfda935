"""Learned rows: ``pair-netvlad`` and ``loopgnn`` (GNN scores, unverified) and ``loopgnn-ransac``.

All three go through the clique-scorer interface of ``loopgnn_ros.core.model.scorer``. ``online``
drives ``LoopDetector``; ``paper`` scores the clique of every keyframe over the whole sequence and
averages each pair's query-edge scores over the cliques it appears in (at most two: once as the
query's edge, once as the candidate's).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from loopgnn_ros.core.index import RetrievalConfig
from loopgnn_ros.core.sequence_guide import SequenceGuide, SequenceGuideConfig, neighbour_ranks
from loopgnn_ros.learn.methods.runners import cliques_to_pairs, node_accepts, run_detector
from loopgnn_ros.learn.methods.scores import PairScores
from loopgnn_ros.learn.methods.sequence_data import MethodUnavailableError, SequenceData

__all__ = [
    "GnnMethod",
    "GnnRansacMethod",
    "checkpoint_path",
    "load_gnn_scorer",
    "select_for_verification",
    "top_fraction",
]

_LOG = logging.getLogger(__name__)


def checkpoint_path(data: SequenceData, model: str, extractor: str) -> Path:
    """Return the checkpoint of ``model`` for ``extractor``: given, else in ``weights_dir``, else shipped.

    Checkpoints are named ``<model>.pt`` for xfeat and ``<model>_<extractor>.pt`` for the others.
    """
    given = data.settings.checkpoint(model)
    if given is not None and extractor == data.settings.extractor:
        return given
    filename = f"{model}.pt" if extractor == "xfeat" else f"{model}_{extractor}.pt"
    local = data.settings.local_weights(filename)
    if local is not None:
        return local
    try:
        from loopgnn_ros.core.model.scorer import shipped_checkpoint_path
    except ImportError as exc:
        raise MethodUnavailableError(f"{model} needs loopgnn_ros.core.model.scorer ({exc})") from exc
    return Path(shipped_checkpoint_path(model)).with_name(filename)


def load_gnn_scorer(data: SequenceData, model: str, extractor: str) -> Any:
    """Load (once per sequence) the clique scorer of ``model``.

    Raises:
        MethodUnavailableError: if the model code or the checkpoint is missing.
    """
    path = checkpoint_path(data, model, extractor)
    key = ("scorer", str(path))
    if key in data.memo:
        return data.memo[key]
    from loopgnn_ros.core.features import available_extractors

    if extractor not in available_extractors():
        raise MethodUnavailableError(f"the {extractor} extractor is not installed here")
    if not path.is_file():
        where = f"{data.settings.weights_dir} or {path}" if data.settings.weights_dir else str(path)
        raise MethodUnavailableError(
            f"no {model} checkpoint for {extractor} at {where}: train one with `loopgnn train` "
            f"(--weights-dir for the extractor ablation) or pass --checkpoint"
        )
    from loopgnn_ros.core.model.scorer import load_scorer

    scorer = load_scorer(path, device=data.settings.device)
    trained_on = getattr(getattr(scorer, "info", None), "extractor", extractor)
    if trained_on != extractor:
        raise MethodUnavailableError(
            f"checkpoint {path} was trained on {trained_on} features, not {extractor}: "
            f"pass a {model} checkpoint trained on {extractor}"
        )
    data.memo[key] = scorer
    return scorer


class GnnMethod:
    """Unverified clique scores of a learned model (``loopgnn``, or ``pair-netvlad`` = depth 0).

    Args:
        model: ``loopgnn`` or ``pair-netvlad``.
        retrieval_ratio: neighbourhood override (the ``neighbourhood`` experiment), None = settings.
        extractor: local features override (the ``extractor`` experiment), None = settings.
        name: row name, default ``model``.
    """

    verifies = False

    def __init__(
        self,
        model: str = "loopgnn",
        *,
        retrieval_ratio: float | None = None,
        extractor: str | None = None,
        name: str | None = None,
    ) -> None:
        self.model = model
        self.retrieval_ratio = retrieval_ratio
        self.extractor = extractor
        self.name = name or model

    def _retrieval(self, data: SequenceData) -> RetrievalConfig:
        """Return the neighbourhood of this row.

        A ratio override scales the clique floor by the same factor (floor 20 at 1 % becomes 10 at 0.5 %),
        so on maps too short for the ratio alone (under ~2000 keyframes) the ablation rows still differ
        in the proportions of the paper's 0.5 / 1 / 1.5 %.
        """
        cfg = data.settings.retrieval
        if self.retrieval_ratio is None:
            return cfg
        scale = self.retrieval_ratio / cfg.retrieval_ratio if cfg.retrieval_ratio > 0 else 1.0
        return dataclasses.replace(
            cfg,
            retrieval_ratio=self.retrieval_ratio,
            min_neighbours=min(cfg.max_neighbours, round(cfg.min_neighbours * scale)),
        )

    def run(self, data: SequenceData) -> PairScores:
        """Score the retrieved pairs of one sequence (memoised: loopgnn-ransac reuses them)."""
        ext = self.extractor or data.settings.extractor
        retrieval = self._retrieval(data)
        key = ("gnn", self.model, ext, retrieval)
        if key in data.memo:
            cached: PairScores = data.memo[key]
            return cached
        scorer = load_gnn_scorer(data, self.model, ext)
        if data.settings.protocol == "online":
            pairs = run_detector(
                data, scorer, extractor=ext, mode="scores", retrieval=retrieval, desc=self.name
            )
        else:
            pairs = self._paper(data, scorer, ext, retrieval)
        data.memo[key] = pairs
        return pairs

    def _paper(self, data: SequenceData, scorer: Any, ext: str, retrieval: RetrievalConfig) -> PairScores:
        sim = data.similarity(ext)
        feats = data.features(ext)
        neighbourhoods = data.vlad_neighbourhoods(ext, retrieval)
        tic = time.perf_counter()
        embeddings = None
        if scorer.needs_embedding:
            batch = getattr(scorer, "embed_descriptors", None)
            chunks = [feats[i : i + 32] for i in range(0, len(feats), 32)]
            embeddings = np.concatenate(
                [
                    np.asarray(batch([f.descriptors for f in c]) if batch else [scorer.embed(f) for f in c])
                    for c in data.progress(chunks, "embed")
                ]
            ).astype(np.float32)

        def score(q: int, cands: np.ndarray) -> np.ndarray:
            clique = np.r_[q, cands]
            emb = None if embeddings is None else embeddings[clique]
            return np.asarray(scorer.score(emb, sim[np.ix_(clique, clique)]), dtype=np.float64)

        pairs = cliques_to_pairs(data, neighbourhoods, score, self.name)
        pairs.seconds = time.perf_counter() - tic
        return pairs


def _groups(visit: np.ndarray, query: np.ndarray, *, by_query: bool, chunk: int = 64) -> list[np.ndarray]:
    """Split the visiting order into one group per query keyframe, or into chunks when order is free."""
    if visit.size == 0:
        return []
    if not by_query:
        return [visit[i : i + chunk] for i in range(0, visit.size, chunk)]
    starts = np.flatnonzero(np.diff(query[visit])) + 1
    return list(np.split(visit, starts))


def _rank_neighbours(
    config: SequenceGuideConfig,
    base: PairScores,
    *,
    score: np.ndarray,
    verified: np.ndarray,
    ratios: np.ndarray,
    confirmed: np.ndarray,
) -> None:
    """Rank, in place, each query's unverified pairs next to a strong loop of it (the node's rule)."""
    if config.rank_width <= 0 or not confirmed.any():
        return
    for group in _groups(np.argsort(base.query, kind="stable"), base.query, by_query=True):
        if confirmed[group].any():
            score[group] = neighbour_ranks(
                config,
                match_ids=base.match[group],
                ranks=score[group],
                verified=verified[group],
                inlier_ratios=ratios[group],
                confirmed=confirmed[group],
            )


def top_fraction(scores: np.ndarray, fraction: float) -> np.ndarray:
    """Return the indices of the top ``fraction`` of ``scores``, best first (at least one if it is > 0)."""
    if scores.size == 0 or fraction <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.argsort(-scores, kind="stable")[: max(1, math.ceil(fraction * scores.size))]


def select_for_verification(scores: np.ndarray, fraction: float, threshold: float) -> np.ndarray:
    """Return the indices to verify, best first: the top ``fraction`` (>= 1) and all above ``threshold``."""
    if scores.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-scores, kind="stable")
    top = max(1, math.ceil(fraction * scores.size)) if fraction > 0 else 0
    above = int(np.count_nonzero(scores > threshold))
    return order[: max(top, above)]


@dataclasses.dataclass(frozen=True)
class _Budget:
    """How many pairs beyond the paper's top fraction the paper protocol may verify (defaults: no limit).

    Attributes:
        total: at most this many in all.
        rate: at most this many per pair of the keyframes visited so far (their running share).
    """

    total: float = math.inf
    rate: float = math.inf

    @classmethod
    def of(cls, budget: float, running: float, fraction: float, kept: int, n_pairs: int) -> _Budget:
        """Return what is left beside the ``kept`` pairs of the top ``fraction`` (0 = no limit).

        At most ``budget`` of the ``n_pairs`` in all, ``kept`` included, and ``running`` of the pairs seen
        so far, the kept ones counted at their share ``fraction``.
        """
        total = max(0, math.floor(budget * n_pairs) - kept) if budget > 0 else math.inf
        rate = max(0.0, running - fraction) if running > 0 else math.inf
        return cls(total, rate)

    @property
    def limited(self) -> bool:
        """Whether either budget is finite."""
        return math.isfinite(self.total) or math.isfinite(self.rate)

    def allows(self, extra: int, seen: int) -> bool:
        """Return whether ``extra`` pairs beyond the kept ones fit, ``seen`` pairs visited so far."""
        return extra <= self.total and extra <= self.rate * seen


class GnnRansacMethod:
    """LoopGNN + RANSAC: verify the pairs the GNN ranks best, follow confirmed loops, rank by the loop rule.

    Online protocol: the detector node itself (:func:`run_detector` in ``rule`` mode), so the pairs
    verified per keyframe, their rank and the closures published are exactly the node's
    (:class:`~loopgnn_ros.core.loop_rule.LoopRule`, ``settings.rule``). Paper protocol: the paper's
    global pick, the top ``ransac_fraction`` of all scored pairs, always verified; then, keyframe by
    keyframe and best score first, every score above ``ransac_threshold`` and the pairs the sequence guide
    suggests (continuing a loop confirmed for a recent keyframe), within two budgets
    (:class:`_Budget`): at most ``ransac_budget`` of all scored pairs verified in all, the paper's
    included, and at most ``ransac_running_budget`` of the pairs of the keyframes visited so far. With
    ``top_n`` the ``top_n`` best scores are verified, plus the loops they start, without a budget (the
    efficiency curve). Verified pairs are ranked and accepted by the same loop rule; unverified pairs keep
    their GNN score.

    Args:
        model: the GNN model whose scores pick the pairs.
        top_n: verify the ``top_n`` best scores (the efficiency curve) instead of the protocol's pick.
        guided: follow confirmed loops as the settings say; False = the pick alone.
    """

    name = "loopgnn-ransac"
    verifies = True

    def __init__(self, model: str = "loopgnn", *, top_n: int | None = None, guided: bool = True) -> None:
        self.base = GnnMethod(model)
        self.top_n = top_n
        self.guided = guided

    def run(self, data: SequenceData) -> PairScores:
        """Score and verify the pairs of one sequence."""
        if data.settings.protocol == "online" and self.top_n is None:
            return self._node(data)
        base = self.base.run(data)
        if self.top_n is not None:
            chosen = np.argsort(-base.score, kind="stable")[: self.top_n]
            return self._verify(data, base, chosen, kept=chosen, budget=_Budget())
        settings = data.settings
        chosen = select_for_verification(base.score, settings.ransac_fraction, settings.ransac_threshold)
        kept = top_fraction(base.score, settings.ransac_fraction)
        shares = (settings.ransac_budget, settings.ransac_running_budget, settings.ransac_fraction)
        budget = _Budget.of(*shares, kept.size, len(base))
        return self._verify(data, base, chosen, kept=kept, budget=budget)

    def _node(self, data: SequenceData) -> PairScores:
        """Run the detector with the node's loop rule (``guided=False`` turns the sequence guide off)."""
        ext = data.settings.extractor
        scorer = load_gnn_scorer(data, self.base.model, ext)
        guide = None if self.guided else SequenceGuideConfig(depth=0, rank_width=0)
        return run_detector(data, scorer, extractor=ext, mode="rule", sequence=guide, desc=self.name)

    def _verify(
        self, data: SequenceData, base: PairScores, chosen: np.ndarray, *, kept: np.ndarray, budget: _Budget
    ) -> PairScores:
        """Verify ``chosen`` plus the pairs the guide suggests; rank and accept them by the loop rule.

        ``kept`` (a subset of ``chosen``) is always verified; the other pairs only while ``budget`` allows.
        """
        ext = data.settings.extractor
        rule = data.settings.rule
        tic = time.perf_counter()
        seeds = np.zeros(len(base), dtype=bool)
        seeds[chosen] = True
        keep = np.zeros(len(base), dtype=bool)
        keep[kept] = True
        config = data.settings.sequence if self.guided else SequenceGuideConfig(depth=0, rank_width=0)
        guide = SequenceGuide(config)
        by_query = guide.config.enabled or budget.limited
        # keyframe by keyframe (the guide only looks back), best score first within a keyframe
        visit = np.lexsort((-base.score, base.query)) if by_query else chosen
        score = np.asarray(base.score, dtype=np.float64).copy()
        verified = np.zeros(len(base), dtype=bool)
        accepted = np.zeros(len(base), dtype=bool)  # what the node would publish (its accept rule)
        poses = {}
        confirmed = np.zeros(len(base), dtype=bool)
        ratios = np.zeros(len(base), dtype=np.float64)
        extra = seen = 0  # pairs verified beyond ``kept``; pairs of the keyframes visited so far
        for group in data.progress(_groups(visit, base.query, by_query=by_query), self.name):
            # the guide only looks at earlier keyframes: a keyframe's pairs are chosen before any is verified
            seen += len(group)
            todo = [int(i) for i in group if keep[i]]
            for i in group:
                if not budget.allows(extra + 1, seen):
                    break
                if not keep[i] and (seeds[i] or guide.suggests(int(base.query[i]), int(base.match[i]))):
                    todo.append(int(i))
                    extra += 1
            outcomes = data.verify_many(ext, [(int(base.query[i]), int(base.match[i])) for i in todo])
            for idx, outcome in zip(todo, outcomes, strict=True):
                confirmed[idx] = rule.confirms(outcome.accepted, outcome.T_query_match)
                ratios[idx] = outcome.inlier_ratio
                guide.observe(
                    int(base.query[idx]), int(base.match[idx]), confirmed[idx], outcome.inlier_ratio
                )
                score[idx] = rule.rank(float(base.score[idx]), outcome.accepted, outcome.inlier_ratio)
                verified[idx] = True
                accepted[idx] = node_accepts(rule, float(base.score[idx]), outcome)
                if outcome.T_query_match is not None:
                    poses[idx] = outcome.T_query_match
        _rank_neighbours(config, base, score=score, verified=verified, ratios=ratios, confirmed=confirmed)
        _LOG.debug(
            "%s: verified %d of %d pairs (%d of the top fraction, %d more by score, %d following a loop)",
            data.name,
            verified.sum(),
            len(base),
            np.count_nonzero(keep),
            np.count_nonzero(verified & seeds & ~keep),
            np.count_nonzero(verified & ~seeds),
        )
        return PairScores(
            base.query,
            base.match,
            score,
            verified,
            poses,
            seconds=base.seconds + time.perf_counter() - tic,
            accepted=accepted,
        )
