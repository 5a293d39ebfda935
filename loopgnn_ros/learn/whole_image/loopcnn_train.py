"""Training LoopCNN: the backbone as a place classifier, then PCA whitening on the training images.

Each class is a ground-truth position cell of one training sequence (:func:`place_cells`), seen through
small geometric and photometric changes (:func:`augment`). Each epoch's descriptor is scored by the
recall@1 of the validation sequences (:func:`~loopgnn_ros.learn.whole_image.validation.place_recall_at_1`),
and the best epoch is kept.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from loopgnn_ros.learn.image_sets import ImageSet
from loopgnn_ros.learn.whole_image.loopcnn import (
    AugmentSettings,
    LoopCnnDescriber,
    LoopCnnNet,
    LoopCnnTrainConfig,
    fit_pca_whitening,
    pooled_features,
    round_to_half,
    to_tensor,
)
from loopgnn_ros.learn.whole_image.validation import place_recall_at_1

__all__ = ["PlaceLabels", "augment", "place_cells", "train_loopcnn"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlaceLabels:
    """Class labels of the training images.

    Attributes:
        set_index: ``M`` index of each labelled image's set.
        image_index: ``M`` index of the image in its set.
        label: ``M`` class (one per kept cell of one set).
        n_classes: number of classes.
    """

    set_index: npt.NDArray[np.int64]
    image_index: npt.NDArray[np.int64]
    label: npt.NDArray[np.int64]
    n_classes: int


def _ground_axes(positions: npt.NDArray[np.float64]) -> tuple[int, int]:
    """Return the two axes of the largest position range (the ground plane, whichever way z points)."""
    extent = np.nanmax(positions, axis=0) - np.nanmin(positions, axis=0)
    first, second = np.argsort(-extent)[:2]
    return int(first), int(second)


def _heading_bins(ground: npt.NDArray[np.float64], bins: int) -> npt.NDArray[np.int64]:
    """Return each keyframe's direction of travel (from its neighbours' positions) in ``bins`` sectors."""
    if bins == 1 or len(ground) < 2:
        return np.zeros(len(ground), dtype=np.int64)
    step = np.gradient(ground, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    return (np.floor((heading + np.pi) / (2 * np.pi) * bins).astype(np.int64)) % bins


def place_cells(
    sets: Sequence[ImageSet], cell_m: float, min_images: int, heading_bins: int = 1
) -> PlaceLabels:
    """Label each image with its ``cell_m`` ground-plane grid cell, one class per (set, cell).

    With ``heading_bins`` > 1 a class is a cell and a sector of the direction of travel (a view of the
    place). Images without a position and classes with fewer than ``min_images`` images get no label.
    """
    set_idx: list[npt.NDArray[np.int64]] = []
    image_idx: list[npt.NDArray[np.int64]] = []
    labels: list[npt.NDArray[np.int64]] = []
    n_classes = 0
    for s, image_set in enumerate(sets):
        known = np.flatnonzero(np.isfinite(image_set.positions).all(axis=1))
        if len(known) == 0:
            continue
        positions = image_set.positions[known]
        a, b = _ground_axes(positions)
        ground = positions[:, [a, b]]
        cells = np.floor((ground - ground.min(axis=0)) / cell_m).astype(np.int64)
        cells = np.column_stack([cells, _heading_bins(ground, heading_bins)])
        _, cell_of, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
        cell_of = cell_of.reshape(-1)
        kept = np.flatnonzero(counts >= min_images)
        relabel = np.full(len(counts), -1, dtype=np.int64)
        relabel[kept] = n_classes + np.arange(len(kept))
        label = relabel[cell_of]
        mask = label >= 0
        set_idx.append(np.full(int(mask.sum()), s, dtype=np.int64))
        image_idx.append(known[mask].astype(np.int64))
        labels.append(label[mask])
        n_classes += len(kept)
    if n_classes == 0:
        raise ValueError(
            f"no {cell_m:g} m place cell has {min_images} images with ground-truth positions: "
            "train on sequences with positions, or lower min_cell_images / raise cell_m"
        )
    return PlaceLabels(np.concatenate(set_idx), np.concatenate(image_idx), np.concatenate(labels), n_classes)


def _random_homography(
    width: int, height: int, settings: AugmentSettings, rng: np.random.Generator
) -> npt.NDArray[np.float64]:
    """Return a 3 x 3 warp: zoom in about the centre, shift, and jitter the four corners."""
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=np.float64)
    centre = corners.mean(axis=0)
    zoom = 1.0 + rng.uniform(0.0, settings.max_zoom)
    shift = rng.uniform(-1.0, 1.0, 2) * settings.max_shift * np.array([width, 0.5 * height])
    jitter = rng.uniform(-1.0, 1.0, (4, 2)) * settings.max_perspective * np.array([width, height])
    source = centre + (corners - centre) / zoom + shift + jitter
    warp = cv2.getPerspectiveTransform(source.astype(np.float32), corners.astype(np.float32))
    return np.asarray(warp, dtype=np.float64)


def augment(
    images: npt.NDArray[np.uint8], settings: AugmentSettings, rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    """Return randomly warped and brightness/contrast-jittered copies, ``N x H x W x 3`` float in 0..255."""
    n, height, width, _ = images.shape
    out = np.empty(images.shape, dtype=np.float32)
    for i in range(n):
        warp = _random_homography(width, height, settings, rng)
        out[i] = cv2.warpPerspective(
            images[i], warp, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
        )
    contrast = 1.0 + rng.uniform(-1.0, 1.0, (n, 1, 1, 1)) * settings.max_contrast
    brightness = rng.uniform(-1.0, 1.0, (n, 1, 1, 1)) * settings.max_brightness * 255.0
    mean = out.mean(axis=(1, 2, 3), keepdims=True)
    out = (out - mean) * contrast.astype(np.float32) + mean + brightness.astype(np.float32)
    return np.clip(out, 0.0, 255.0, out=out)


def _checkpoint_config(config: LoopCnnTrainConfig) -> dict[str, Any]:
    """Return ``config`` as primitives (tuples as lists)."""
    out = asdict(config)
    out["widths"] = list(config.widths)
    return out


def _whitened_describer(
    net: LoopCnnNet, train: list[ImageSet], config: LoopCnnTrainConfig
) -> LoopCnnDescriber:
    """Return a describer of a float16-rounded copy of ``net``, whitened on the training images."""
    device = torch.device(config.device)
    frozen = round_to_half(copy.deepcopy(net))
    features = torch.cat([pooled_features(frozen, s.images, device) for s in train]).cpu().numpy()
    dim = min(config.pca_dim, features.shape[1], len(features) - 1)
    if dim < config.pca_dim:
        _LOG.warning(
            "PCA keeps %d dimensions, not %d: only %d training images", dim, config.pca_dim, len(features)
        )
    mean, projection = fit_pca_whitening(features, dim)
    return LoopCnnDescriber(frozen, mean, projection, config=_checkpoint_config(config), device=config.device)


def _val_recall(describer: LoopCnnDescriber, val: list[ImageSet], config: LoopCnnTrainConfig) -> float:
    """Return the mean recall@1 of the validation sets that have revisits (NaN if none has)."""
    recalls = [
        place_recall_at_1(
            describer.describe(s.images),
            s.positions,
            radius_m=config.val_radius_m,
            exclude=config.val_min_gap,
        )
        for s in val
    ]
    known = [r for r in recalls if np.isfinite(r)]
    return float(np.mean(known)) if known else float("nan")


@dataclass
class _Step:
    """What one optimisation step needs: the backbone, the classifier head and their optimiser."""

    net: LoopCnnNet
    head: nn.Module
    optimiser: torch.optim.Optimizer
    schedule: torch.optim.lr_scheduler.LRScheduler
    criterion: nn.Module


def _train_epoch(
    step: _Step,
    train: list[ImageSet],
    labels: PlaceLabels,
    targets: torch.Tensor,
    config: LoopCnnTrainConfig,
    *,
    rng: np.random.Generator,
    epoch: int,
    progress: bool,
) -> tuple[float, float, int]:
    """Run one epoch over the labelled images; return (summed loss, correct predictions, images)."""
    from tqdm import tqdm

    device = torch.device(config.device)
    step.net.train()
    step.head.train()
    order = rng.permutation(len(labels.label))
    total = correct = 0.0
    bar = tqdm(
        range(0, len(order), config.batch_size), desc=f"epoch {epoch}", unit="batch", disable=not progress
    )
    for b in bar:
        idx = order[b : b + config.batch_size]
        batch = np.stack(
            [train[s].images[i] for s, i in zip(labels.set_index[idx], labels.image_index[idx], strict=True)]
        )
        logits = step.head(step.net(to_tensor(augment(batch, config.augment, rng), device)))
        loss = step.criterion(logits, targets[idx])
        step.optimiser.zero_grad()
        loss.backward()
        step.optimiser.step()
        step.schedule.step()
        total += float(loss.detach()) * len(idx)
        correct += float((logits.argmax(dim=1) == targets[idx]).sum())
        bar.set_postfix(loss=f"{total / (b + len(idx)):.3f}")
    return total, correct, len(order)


def train_loopcnn(
    train: list[ImageSet], val: list[ImageSet], config: LoopCnnTrainConfig, *, progress: bool = True
) -> LoopCnnDescriber:
    """Train the backbone as a place classifier on ``train``, then fit the PCA whitening on its images.

    Each epoch is scored by the recall@1 of ``val`` (when it has loops with ground truth); the best epoch
    is kept, otherwise the last.

    Raises:
        ValueError: if no training image falls in a place cell with enough images.
    """
    if config.epochs < 1:
        raise ValueError(f"epochs must be at least 1, got {config.epochs}")
    start = time.monotonic()
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    device = torch.device(config.device)
    labels = place_cells(train, config.cell_m, config.min_cell_images, config.heading_bins)
    _LOG.info("loopcnn: %d training images in %d place classes", len(labels.label), labels.n_classes)
    net = LoopCnnNet(config.widths, config.feature_dim).to(device)
    head = nn.Sequential(nn.Dropout(config.dropout), nn.Linear(config.feature_dim, labels.n_classes)).to(
        device
    )
    params = [*net.parameters(), *head.parameters()]
    optimiser = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = -(-len(labels.label) // config.batch_size)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, config.lr, total_steps=config.epochs * steps_per_epoch, pct_start=0.15
    )
    criterion = nn.CrossEntropyLoss(label_smoothing=config.label_smoothing)
    targets = torch.as_tensor(labels.label, device=device)
    history: list[dict[str, float]] = []
    best: LoopCnnDescriber | None = None
    best_score, best_epoch, stale = -1.0, 0, 0
    for epoch in range(1, config.epochs + 1):
        step = _Step(net, head, optimiser, schedule, criterion)
        total, correct, n = _train_epoch(
            step, train, labels, targets, config, rng=rng, epoch=epoch, progress=progress
        )
        order_len = n
        row = {"epoch": float(epoch), "loss": total / order_len, "train_acc": correct / order_len}
        describer = _whitened_describer(net, train, config)
        recall = _val_recall(describer, val, config)
        row["val_recall_at_1"] = recall
        history.append(row)
        _LOG.info(
            "epoch %d: loss %.4f  train acc %.3f  val recall@1 %.3f",
            epoch,
            row["loss"],
            row["train_acc"],
            recall,
        )
        score = recall if np.isfinite(recall) else float(epoch)
        if best is None or score >= best_score:  # a tie goes to the longer-trained epoch
            best, best_score, best_epoch, stale = describer, score, epoch, 0
        else:
            stale += 1
            if 0 < config.patience <= stale:
                _LOG.info("early stop: no validation improvement for %d epochs", stale)
                break
    if best is None:  # unreachable: epochs >= 1
        raise RuntimeError("no epoch was trained")
    chosen = history[best_epoch - 1]
    best.meta = {
        "epochs": len(history),
        "best_epoch": best_epoch,
        "train_sequences": [s.name for s in train],
        "val_sequences": [s.name for s in val],
        "train_images": int(sum(len(s) for s in train)),
        "classes": labels.n_classes,
        "val_recall_at_1": chosen["val_recall_at_1"],
        "train_accuracy": chosen["train_acc"],
        "history": history,
        "wall_s": time.monotonic() - start,
    }
    return best
