"""LoopCNN (Zhang et al., ICAC 2017): whole-image CNN features, PCA whitening, cosine similarity.

The paper describes a keyframe by a pretrained network's pooled convolutional features, whitened by PCA.
Pretrained weights cannot be fetched here, so the backbone (:class:`LoopCnnNet`, four conv stages with
batch norm and global average pooling) is trained on the training worlds as a place classifier
(``loopcnn_train.train_loopcnn``; classes are ground-truth position cells). The descriptor is the pooled
feature, L2-normalised, PCA-whitened on the training images and L2-normalised again
(:class:`LoopCnnDescriber`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from loopgnn_ros.learn.image_sets import INPUT_SIZE

__all__ = [
    "AugmentSettings",
    "LoopCnnDescriber",
    "LoopCnnNet",
    "LoopCnnTrainConfig",
    "fit_pca_whitening",
    "pooled_features",
    "round_to_half",
    "to_tensor",
    "whiten",
]

_Net = TypeVar("_Net", bound=nn.Module)

#: per-channel RGB mean and standard deviation of the input (0..255 scale)
_RGB_MEAN = (0.485 * 255, 0.456 * 255, 0.406 * 255)
_RGB_STD = (0.229 * 255, 0.224 * 255, 0.225 * 255)


@dataclass(frozen=True)
class AugmentSettings:
    """Ranges of the random image changes (fractions of the image size or of the intensity)."""

    max_shift: float = 0.08
    max_zoom: float = 0.15
    max_perspective: float = 0.05
    max_brightness: float = 0.2
    max_contrast: float = 0.25


@dataclass(frozen=True)
class LoopCnnTrainConfig:
    """How LoopCNN is trained.

    Attributes:
        epochs: passes over the labelled training images (one-cycle learning-rate schedule).
        lr: AdamW peak learning rate.
        weight_decay: AdamW weight decay.
        batch_size: images per step.
        cell_m: side of the ground-plane grid cells that are the classes.
        min_cell_images: classes with fewer images are dropped.
        heading_bins: sectors of the direction of travel per cell (1: a class is a cell).
        widths: channels of the stem and the first two stages.
        feature_dim: channels of the last stage, the pooled feature's dimension.
        pca_dim: whitened descriptor dimension.
        dropout: dropout before the classifier (training only).
        label_smoothing: cross-entropy label smoothing.
        patience: stop after this many epochs without a better validation recall (0 = never: the
            one-cycle schedule anneals to the last epoch, and early epochs are noisy).
        augment: ranges of the random image changes.
        val_radius_m: a retrieved keyframe within this distance is the same place.
        val_min_gap: retrieval ignores keyframes this close in the sequence.
        seed: random seed (weights, order, augmentation).
        device: torch device to train on.
    """

    epochs: int = 24
    lr: float = 2e-3
    weight_decay: float = 5e-4
    batch_size: int = 32
    cell_m: float = 10.0
    min_cell_images: int = 8
    heading_bins: int = 1
    widths: tuple[int, int, int] = (32, 64, 128)
    feature_dim: int = 256
    pca_dim: int = 128
    dropout: float = 0.2
    label_smoothing: float = 0.1
    patience: int = 0
    augment: AugmentSettings = field(default_factory=AugmentSettings)
    val_radius_m: float = 10.0
    val_min_gap: int = 30
    seed: int = 0
    device: str = "cpu"


def _conv_block(c_in: int, c_out: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class LoopCnnNet(nn.Module):
    """The backbone: ``[B x 3 x H x W]`` RGB (0..255) to ``[B x D]`` globally average-pooled features."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, widths: tuple[int, int, int] = (32, 64, 128), feature_dim: int = 256) -> None:
        super().__init__()
        w0, w1, w2 = widths
        self.register_buffer("mean", torch.tensor(_RGB_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_RGB_STD).view(1, 3, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_block(3, w0, 5, 2), nn.MaxPool2d(2))
        self.stage1 = nn.Sequential(_conv_block(w0, w1), nn.MaxPool2d(2))
        self.stage2 = nn.Sequential(_conv_block(w1, w2), _conv_block(w2, w2), nn.MaxPool2d(2, ceil_mode=True))
        self.stage3 = _conv_block(w2, feature_dim)
        self.feature_dim = feature_dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Return ``[B x D]`` features of ``[B x 3 x H x W]`` float RGB images in 0..255."""
        x = (images - self.mean) / self.std
        x = self.stage3(self.stage2(self.stage1(self.stem(x))))
        return x.mean(dim=(2, 3))


def to_tensor(images: np.ndarray, device: torch.device) -> torch.Tensor:
    """Return ``[B x 3 x H x W]`` float32 of ``N x H x W x 3`` images (uint8 or float, 0..255)."""
    return torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float()


def fit_pca_whitening(
    features: npt.NDArray[np.floating], dim: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Fit PCA whitening to ``N x D`` features.

    Returns:
        ``mean`` (``D``) and ``projection`` (``D x dim``): ``(x - mean) @ projection`` has identity
        covariance on the fitted features.

    Raises:
        ValueError: if ``dim`` exceeds ``min(D, N - 1)``.
    """
    x = np.asarray(features, dtype=np.float64)
    n, d = x.shape
    if not 0 < dim <= min(d, n - 1):
        raise ValueError(f"PCA dimension {dim} must be in 1..min(D={d}, N-1={n - 1}): fit on more features")
    mean = x.mean(axis=0)
    centred = x - mean
    eigenvalues, eigenvectors = np.linalg.eigh(centred.T @ centred / (n - 1))
    order = np.argsort(eigenvalues)[::-1][:dim]
    floor = 1e-9 * max(float(eigenvalues.max()), 1e-12)
    projection = eigenvectors[:, order] / np.sqrt(np.maximum(eigenvalues[order], floor))
    return mean.astype(np.float32), projection.astype(np.float32)


def whiten(features: torch.Tensor, mean: torch.Tensor, projection: torch.Tensor) -> torch.Tensor:
    """Return L2-normalised ``(features - mean) @ projection`` (``[N x D]`` to ``[N x dim]``)."""
    return nn.functional.normalize((features - mean) @ projection, dim=1)


def round_to_half(net: _Net) -> _Net:
    """Round ``net``'s floating-point weights to float16 precision (what a checkpoint stores), in place."""
    with torch.no_grad():
        for tensor in net.state_dict().values():
            if tensor.is_floating_point():
                tensor.copy_(tensor.half().float())
    return net


def _check_images(images: np.ndarray) -> np.ndarray:
    arr = np.asarray(images)
    w, h = INPUT_SIZE
    if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[1:] != (h, w, 3):
        raise ValueError(
            f"expected N x {h} x {w} x 3 uint8 RGB images, got {arr.dtype} {arr.shape}: "
            "prepare keyframes with loopgnn_ros.learn.image_sets.resize_for_network"
        )
    return arr


def pooled_features(
    net: LoopCnnNet, images: npt.NDArray[np.uint8], device: torch.device, batch_size: int = 64
) -> torch.Tensor:
    """Return ``[N x D]`` L2-normalised features of ``N x H x W x 3`` uint8 RGB images (eval mode)."""
    net.eval()
    chunks = [torch.zeros((0, net.feature_dim), device=device)]
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            batch = to_tensor(images[start : start + batch_size], device)
            chunks.append(nn.functional.normalize(net(batch), dim=1))
    return torch.cat(chunks)


class LoopCnnDescriber:
    """A trained LoopCNN: ``N x H x W x 3`` uint8 RGB keyframes to ``N x dim`` whitened descriptors.

    The backbone's weights are held at float16 precision, as a checkpoint stores them, so a saved and
    reloaded describer gives the same descriptors.
    """

    name = "loopcnn"

    def __init__(
        self,
        net: LoopCnnNet,
        pca_mean: npt.ArrayLike,
        pca_projection: npt.ArrayLike,
        *,
        config: dict[str, Any],
        meta: dict[str, Any] | None = None,
        device: str = "cpu",
        batch_size: int = 64,
    ) -> None:
        self.device = torch.device(device)
        self.net = round_to_half(net).to(self.device).eval()
        self.pca_mean = torch.as_tensor(np.asarray(pca_mean, dtype=np.float32), device=self.device)
        self.pca_projection = torch.as_tensor(
            np.asarray(pca_projection, dtype=np.float32), device=self.device
        )
        self.config = config
        self.meta: dict[str, Any] = {} if meta is None else meta
        self.batch_size = batch_size

    @property
    def dim(self) -> int:
        """Return the descriptor dimension."""
        return int(self.pca_projection.shape[1])

    def describe(self, images: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Return ``N x dim`` float32 L2-normalised descriptors of ``N x H x W x 3`` uint8 RGB images.

        Raises:
            ValueError: if the images are not uint8 RGB at :data:`INPUT_SIZE`.
        """
        features = pooled_features(self.net, _check_images(images), self.device, self.batch_size)
        with torch.inference_mode():
            out = whiten(features, self.pca_mean, self.pca_projection)
        return out.cpu().numpy().astype(np.float32)

    def to_checkpoint(self) -> dict[str, Any]:
        """Return the checkpoint dict (weights as float16, loadable with ``weights_only=True``)."""
        state = {
            k: (v.half() if v.is_floating_point() else v).cpu() for k, v in self.net.state_dict().items()
        }
        return {
            "model": self.name,
            "config": dict(self.config),
            "state_dict": state,
            "pca_mean": self.pca_mean.cpu(),
            "pca_projection": self.pca_projection.cpu(),
            "meta": dict(self.meta),
        }

    @classmethod
    def from_checkpoint(cls, checkpoint: dict[str, Any], *, device: str = "cpu") -> LoopCnnDescriber:
        """Build the describer from a :meth:`to_checkpoint` dict.

        Raises:
            ValueError: if the dict is not a LoopCNN checkpoint.
        """
        missing = {"model", "config", "state_dict", "pca_mean", "pca_projection"} - set(checkpoint)
        if missing or checkpoint["model"] != cls.name:
            raise ValueError(
                f"not a loopcnn checkpoint (model {checkpoint.get('model')!r}, missing {sorted(missing)}): "
                "write one with `loopgnn train --model loopcnn`"
            )
        config = checkpoint["config"]
        w0, w1, w2 = (int(w) for w in config["widths"])
        net = LoopCnnNet((w0, w1, w2), int(config["feature_dim"]))
        net.load_state_dict(
            {k: v.float() if v.is_floating_point() else v for k, v in checkpoint["state_dict"].items()}
        )
        return cls(
            net,
            checkpoint["pca_mean"].float().cpu().numpy(),
            checkpoint["pca_projection"].float().cpu().numpy(),
            config=config,
            meta=dict(checkpoint.get("meta", {})),
            device=device,
        )
