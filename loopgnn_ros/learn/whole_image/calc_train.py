"""Training Calc: warped keyframe in, HOG of the unwarped keyframe out (no labels needed)."""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from tqdm import tqdm

from loopgnn_ros.learn.image_sets import ImageSet
from loopgnn_ros.learn.whole_image.calc import CalcConfig, CalcDescriber, CalcNet, gray_tensor, to_gray
from loopgnn_ros.learn.whole_image.hog import hog_descriptors
from loopgnn_ros.learn.whole_image.validation import place_recall_at_1
from loopgnn_ros.learn.whole_image.warp import random_homography, warp_image

__all__ = ["CalcTrainConfig", "train_calc", "warped_batch"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalcTrainConfig:
    """How Calc is trained.

    Attributes:
        epochs: passes over the training images.
        lr: Adam learning rate.
        batch_size: images per step.
        max_shift: corner shift of the random warps, as a fraction of the image size.
        weight_decay: Adam weight decay.
        patience: stop after this many epochs without a better validation figure (0 = never).
        seed: random seed (weights, warps, order).
        network: the network's shape.
    """

    epochs: int = 30
    lr: float = 1e-3
    batch_size: int = 32
    max_shift: float = 0.1
    weight_decay: float = 0.0
    patience: int = 8
    seed: int = 0
    network: CalcConfig = field(default_factory=CalcConfig)


def warped_batch(
    grays: npt.NDArray[np.uint8], rng: np.random.Generator, max_shift: float
) -> npt.NDArray[np.uint8]:
    """Return each grayscale image under its own random projective warp."""
    h, w = grays.shape[1:]
    return np.stack([warp_image(g, random_homography(rng, w, h, max_shift)) for g in grays])


def _validation(
    model: CalcNet,
    grays: list[npt.NDArray[np.uint8]],
    targets: list[torch.Tensor],
    sets: list[ImageSet],
    shift: float,
) -> tuple[float, float]:
    """Return the mean reconstruction loss on warped validation images and the mean place recall@1."""
    describer = CalcDescriber(model.encoder, model.config)
    losses, recalls = [], []
    rng = np.random.default_rng(12345)  # the same warps every epoch
    with torch.inference_mode():
        for g, target, image_set in zip(grays, targets, sets, strict=True):
            pred = model(gray_tensor(warped_batch(g, rng, shift)))
            losses.append(float(torch.nn.functional.mse_loss(pred, target)))
            recalls.append(place_recall_at_1(describer.describe(image_set.images), image_set.positions))
    model.train()
    finite = [r for r in recalls if np.isfinite(r)]
    return float(np.mean(losses)) if losses else float("nan"), float(np.mean(finite)) if finite else float(
        "nan"
    )


def train_calc(
    train: list[ImageSet],
    val: list[ImageSet],
    config: CalcTrainConfig = CalcTrainConfig(),
    *,
    progress: bool = True,
) -> CalcDescriber:
    """Train Calc on ``train`` and return the encoder of the best validation epoch.

    The best epoch is the one with the highest place recall@1 on ``val`` when its keyframes have
    positions, else the lowest validation reconstruction loss, else the last.

    Raises:
        ValueError: if ``train`` holds no images.
    """
    tic = time.perf_counter()
    grays = np.concatenate([to_gray(s.images) for s in train]) if train else np.zeros((0, 1, 1), np.uint8)
    if len(grays) == 0:
        raise ValueError("no training images")
    targets = torch.from_numpy(hog_descriptors(grays))
    val_grays = [to_gray(s.images) for s in val]
    val_targets = [torch.from_numpy(hog_descriptors(g)) for g in val_grays]
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = CalcNet(config.network)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    best: tuple[float, int, dict[str, torch.Tensor]] | None = None
    history: list[dict[str, float]] = []
    stale = 0
    for epoch in tqdm(range(config.epochs), desc="calc", unit="epoch", disable=not progress):
        order = rng.permutation(len(grays))
        total = 0.0
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            x = gray_tensor(warped_batch(grays[idx], rng, config.max_shift))
            loss = torch.nn.functional.mse_loss(model(x), targets[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
        val_loss, val_recall = _validation(model, val_grays, val_targets, val, config.max_shift)
        history.append(
            {"epoch": epoch, "loss": total / len(grays), "val_loss": val_loss, "val_recall": val_recall}
        )
        _LOG.info(
            "calc epoch %d: loss %.5f, val loss %.5f, val place recall@1 %.4f",
            epoch,
            total / len(grays),
            val_loss,
            val_recall,
        )
        figure = (
            val_recall if np.isfinite(val_recall) else (-val_loss if np.isfinite(val_loss) else float(epoch))
        )
        if best is None or figure > best[0]:
            best = (figure, epoch, {k: v.clone() for k, v in model.encoder.state_dict().items()})
            stale = 0
        else:
            stale += 1
            if config.patience and stale >= config.patience:
                break
    assert best is not None
    model.encoder.load_state_dict(best[2])
    chosen = history[best[1]]
    meta = {
        "best_epoch": best[1],
        "epochs_run": len(history),
        "train_images": len(grays),
        "train_sequences": [s.name for s in train],
        "val_sequences": [s.name for s in val],
        "val_loss": chosen["val_loss"],
        "val_place_recall_at_1": chosen["val_recall"],
        "train_loss_first": history[0]["loss"],
        "train_loss_best": chosen["loss"],
        "wall_s": round(time.perf_counter() - tic, 1),
        "train_config": {k: v for k, v in asdict(config).items() if k != "network"},
    }
    return CalcDescriber(model.encoder, config.network, meta)
