"""Train LoopGNN / Pair-NetVLAD on labelled retrieval cliques, with validation and early stopping.

The loss is the binary cross-entropy over every clique edge plus a weighted binary cross-entropy over
the query edges. Validation follows the test protocol: intra-sequence cliques of the validation
sequences, query-edge scores averaged over every clique a pair appears in, AP and MR over those pairs.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.nn import functional as F  # noqa: N812

from loopgnn_ros.core.clique import Clique
from loopgnn_ros.core.metrics import average_precision, max_recall_at_full_precision
from loopgnn_ros.core.model.loopgnn import LoopGNN, pad_cliques
from loopgnn_ros.core.vlad import descriptor_matrix
from loopgnn_ros.learn.dataset import CliquePool

__all__ = [
    "TrainConfig",
    "TrainResult",
    "clique_loss",
    "evaluate_pools",
    "netvlad_vectors",
    "pool_query_scores",
    "train_model",
]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (the paper's defaults).

    ``per_sequence_vocabulary`` and ``own_vocabulary_probability`` record how the pools' VLAD vocabularies
    were chosen (``loopgnn train --per-sequence-vocabulary``: each pool's own, fitted on its keyframes, with
    that probability, else the shipped one); the pools are built with them before training.
    """

    epochs: int = 10
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 2
    query_weight: float = 1.0
    patience: int = 3
    seed: int = 0
    train_keypoints: int = 1024
    freeze_netvlad: bool = False
    device: str = "cpu"
    per_sequence_vocabulary: bool = False
    own_vocabulary_probability: float = 1.0


@dataclass
class TrainResult:
    """A trained model (best validation epoch) and its history."""

    model: LoopGNN
    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = 0
    best_ap: float = 0.0
    best_mr: float = 0.0
    wall_s: float = 0.0

    def meta(self, config: TrainConfig) -> dict[str, Any]:
        """Return a JSON-able summary for the checkpoint."""
        return {
            "train_config": asdict(config),
            "history": self.history,
            "best_epoch": self.best_epoch,
            "val_ap": self.best_ap,
            "val_mr": self.best_mr,
            "wall_s": round(self.wall_s, 1),
        }


def clique_loss(
    logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor, query_weight: float = 1.0
) -> torch.Tensor:
    """Return BCE over all valid edges plus ``query_weight`` x BCE over the query edges.

    Args:
        logits: ``[B x M x M]`` edge logits.
        labels: ``[B x M x M]`` bool ground truth.
        mask: ``[B x M]`` valid nodes.
        query_weight: weight of the query-edge term.
    """
    m = logits.shape[1]
    upper = torch.ones(m, m, dtype=torch.bool, device=logits.device).triu(1)
    pairs = mask[:, :, None] & mask[:, None, :] & upper
    target = labels.to(logits.dtype)
    losses = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    loss = losses[pairs].mean()
    query = pairs[:, 0, :]
    if query_weight > 0 and bool(query.any()):
        loss = loss + query_weight * losses[:, 0, :][query].mean()
    return loss


def _descriptor_tensors(
    sets: Sequence[np.ndarray], dim: int, max_keypoints: int, rng: np.random.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad descriptor sets into ``[B x N x D]`` + mask; with ``rng`` subsample to ``max_keypoints``."""
    chosen = []
    for full in sets:
        keep = full
        if rng is not None and full.shape[0] > max_keypoints:
            keep = full[np.sort(rng.choice(full.shape[0], size=max_keypoints, replace=False))]
        chosen.append(keep)
    n = max([1, *(int(d.shape[0]) for d in chosen)])
    out = np.zeros((len(chosen), n, dim), dtype=np.float32)
    mask = np.zeros((len(chosen), n), dtype=bool)
    for i, d in enumerate(chosen):
        out[i, : d.shape[0]] = descriptor_matrix(d)  # ORB's packed bits -> 256 {0, 1} floats
        mask[i, : d.shape[0]] = True
    return torch.from_numpy(out), torch.from_numpy(mask)


def netvlad_vectors(
    model: LoopGNN, pool: CliquePool, device: str = "cpu", batch_size: int = 32
) -> torch.Tensor:
    """Return the ``[N x C*D]`` NetVLAD vectors of every pool keyframe (all its keypoints, no grad)."""
    dev = torch.device(device)
    n = int(pool.offsets[-1])
    out = torch.zeros((n, model.encoder.netvlad.out_dim), device=dev)
    with torch.inference_mode():
        for start in range(0, n, batch_size):
            nodes = range(start, min(n, start + batch_size))
            desc, mask = _descriptor_tensors(
                [pool.descriptor_set(i) for i in nodes], model.config.descriptor_dim, 0, None
            )
            out[start : start + len(nodes)] = model.encoder.netvlad(desc.to(dev), mask.to(dev))
    return out


def _batch_logits(
    model: LoopGNN,
    pool_cliques: Sequence[tuple[CliquePool, Clique]],
    max_keypoints: int,
    rng: np.random.Generator | None,
    device: torch.device,
    *,
    frozen: dict[int, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Embed every node of a batch of cliques and return logits, labels and node mask.

    With ``frozen`` (pool id -> NetVLAD vectors) only the MLP after NetVLAD runs on the nodes.
    """
    keys = sorted({(id(p), int(n)) for p, c in pool_cliques for n in c.nodes})
    pools = {id(p): p for p, _ in pool_cliques}
    index = {k: i for i, k in enumerate(keys)}
    if frozen is not None:
        emb = model.encoder.mlp(torch.stack([frozen[pid][n] for pid, n in keys]))
    else:
        desc, dmask = _descriptor_tensors(
            [pools[pid].descriptor_set(n) for pid, n in keys], model.config.descriptor_dim, max_keypoints, rng
        )
        emb = model.embed(desc.to(device), dmask.to(device))
    xs = [emb[[index[(id(p), int(n))] for n in c.nodes]] for p, c in pool_cliques]
    sims = [torch.from_numpy(c.similarity).to(device) for _, c in pool_cliques]
    x, sim, mask = pad_cliques(xs, sims)
    labels = torch.zeros_like(sim, dtype=torch.bool)
    for i, (_, c) in enumerate(pool_cliques):
        if c.labels is None:
            raise ValueError("training cliques need ground-truth labels")
        labels[i, : len(c), : len(c)] = torch.from_numpy(c.labels)
    return model.edge_logits(x, sim, mask), labels, mask


def pool_query_scores(
    model: LoopGNN,
    pool: CliquePool,
    device: str = "cpu",
    batch_size: int = 32,
    vectors: torch.Tensor | None = None,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """Score every pool clique's query edges, averaging pairs that appear in several cliques.

    Args:
        model: the network.
        pool: the keyframes and cliques to score.
        device: torch device.
        batch_size: cliques (and keyframes) per forward pass.
        vectors: precomputed NetVLAD vectors of the pool (see :func:`netvlad_vectors`).

    Returns:
        ``[P x 2]`` pool keyframe pairs (i < j), ``[P]`` mean scores, ``[P]`` ground-truth labels.
    """
    dev = torch.device(device)
    model.eval()
    vectors = netvlad_vectors(model, pool, device, batch_size) if vectors is None else vectors
    with torch.inference_mode():
        emb = model.encoder.mlp(vectors.to(dev))
        sums: dict[tuple[int, int], list[float]] = {}
        for start in range(0, len(pool.cliques), batch_size):
            chunk = pool.cliques[start : start + batch_size]
            x, sim, mask = pad_cliques(
                [emb[torch.from_numpy(c.nodes).to(dev)] for c in chunk],
                [torch.from_numpy(c.similarity).to(dev) for c in chunk],
            )
            scores = model.query_scores(x, sim, mask).cpu().numpy()
            for c, row in zip(chunk, scores, strict=True):
                for cand, s in zip(c.candidates, row[: len(c) - 1], strict=True):
                    key = (min(c.query, int(cand)), max(c.query, int(cand)))
                    acc = sums.setdefault(key, [0.0, 0.0])
                    acc[0] += float(s)
                    acc[1] += 1.0
    pairs = np.array(sorted(sums), dtype=np.int64).reshape(-1, 2)
    mean = np.array([sums[(int(a), int(b))][0] / sums[(int(a), int(b))][1] for a, b in pairs], np.float32)
    labels = pool.labels[pairs[:, 0], pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    return pairs, mean, labels


def evaluate_pools(
    model: LoopGNN,
    pools: Sequence[CliquePool],
    device: str = "cpu",
    frozen: dict[int, torch.Tensor] | None = None,
) -> tuple[float, float]:
    """Return mean AP and MR over pools (sequences) with at least one positive pair."""
    aps, mrs = [], []
    for pool in pools:
        vectors = None if frozen is None else frozen.get(id(pool))
        _, scores, labels = pool_query_scores(model, pool, device, vectors=vectors)
        ap = average_precision(labels, scores)
        if ap is None:
            continue
        aps.append(ap)
        mrs.append(max_recall_at_full_precision(labels, scores))
    if not aps:
        _LOG.warning("no validation sequence has a loop among its retrieved pairs: AP/MR are 0")
        return 0.0, 0.0
    return float(np.mean(aps)), float(np.mean(mrs))


def train_model(
    model: LoopGNN,
    train_pools: Sequence[CliquePool],
    val_pools: Sequence[CliquePool],
    config: TrainConfig = TrainConfig(),
    *,
    progress: bool = True,
) -> TrainResult:
    """Train ``model`` on the cliques of ``train_pools``; keep the epoch with the best val AP + MR."""
    from tqdm import tqdm

    start = time.monotonic()
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    device = torch.device(config.device)
    model.to(device)
    items = [(p, c) for p in train_pools for c in p.cliques if len(c) > 1]
    if not items:
        raise ValueError("no training cliques: the training sequences are too short or have no retrievals")
    frozen = None
    if config.freeze_netvlad:
        model.encoder.netvlad.requires_grad_(False)
        frozen = {id(p): netvlad_vectors(model, p, config.device) for p in [*train_pools, *val_pools]}
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(trainable, lr=config.lr, weight_decay=config.weight_decay)
    result = TrainResult(model=model)
    best_score, best_state, stale = -1.0, copy.deepcopy(model.state_dict()), 0
    for epoch in range(1, config.epochs + 1):
        model.train()
        order = rng.permutation(len(items))
        total, steps = 0.0, 0
        bar = tqdm(
            range(0, len(order), config.batch_size), desc=f"epoch {epoch}", unit="batch", disable=not progress
        )
        for b in bar:
            batch = [items[i] for i in order[b : b + config.batch_size]]
            logits, labels, mask = _batch_logits(
                model, batch, config.train_keypoints, rng, device, frozen=frozen
            )
            loss = clique_loss(logits, labels.to(device), mask, config.query_weight)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach())
            steps += 1
            bar.set_postfix(loss=f"{total / steps:.4f}")
        ap, mr = evaluate_pools(model, val_pools, config.device, frozen) if val_pools else (0.0, 0.0)
        result.history.append({"epoch": epoch, "loss": total / max(steps, 1), "val_ap": ap, "val_mr": mr})
        _LOG.info("epoch %d: loss %.4f  val AP %.4f  val MR %.4f", epoch, total / max(steps, 1), ap, mr)
        score = ap + mr if val_pools else -total / max(steps, 1)
        if score > best_score:
            best_score, best_state, stale = score, copy.deepcopy(model.state_dict()), 0
            result.best_epoch, result.best_ap, result.best_mr = epoch, ap, mr
        else:
            stale += 1
            if stale >= config.patience:
                _LOG.info("early stop: no validation improvement for %d epochs", stale)
                break
    model.load_state_dict(best_state)
    model.eval()
    result.wall_s = time.monotonic() - start
    return result
