"""``calc``: Merrill & Huang's convolutional auto-encoder for loop closure (RSS 2018), trained here.

The encoder sees a randomly warped grayscale keyframe (``warp``) and the decoder must rebuild the HOG of
the unwarped one (``hog``), so the bottleneck keeps the scene's layout and forgets small viewpoint changes.
No labels are needed. The descriptor is the flattened bottleneck (4 x 14 x 19 = 1064 values, as in the
paper), L2-normalised and compared by cosine. Only the encoder is shipped; the decoder exists in training.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from loopgnn_ros.learn.image_sets import INPUT_SIZE
from loopgnn_ros.learn.whole_image.hog import HOG_DIM

__all__ = ["CalcConfig", "CalcDescriber", "CalcEncoder", "CalcNet", "to_gray"]


@dataclass(frozen=True)
class CalcConfig:
    """Shape of the Calc network.

    Attributes:
        conv1: channels of the first convolution (5 x 5, stride 2).
        conv2: channels of the second (3 x 3).
        bottleneck: channels of the bottleneck (2 x 2): the descriptor is ``bottleneck x 14 x 19``.
        hidden: width of the decoder's hidden layer.
    """

    conv1: int = 64
    conv2: int = 128
    bottleneck: int = 4
    hidden: int = 1024

    @property
    def descriptor_dim(self) -> int:
        """Return the descriptor length (``bottleneck x 14 x 19`` on 120 x 160 input)."""
        return self.bottleneck * (INPUT_SIZE[1] // 8 - 1) * (INPUT_SIZE[0] // 8 - 1)


class CalcEncoder(nn.Module):
    """120 x 160 grayscale in [0, 1] -> ``bottleneck x 14 x 19`` non-negative features."""

    def __init__(self, config: CalcConfig) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(1, config.conv1, 5, stride=2, padding=2),  # 60 x 80
            nn.ReLU(inplace=True),
            nn.LocalResponseNorm(5),
            nn.MaxPool2d(3, stride=2, padding=1),  # 30 x 40
            nn.Conv2d(config.conv1, config.conv2, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.LocalResponseNorm(5),
            nn.MaxPool2d(2, stride=2),  # 15 x 20
            nn.Conv2d(config.conv2, config.bottleneck, 2),  # 14 x 19
            nn.ReLU(inplace=True),  # as the paper's (validation place recall 0.60 vs 0.50 linear at epoch 2)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the bottleneck of ``N x 1 x 120 x 160`` images."""
        out: torch.Tensor = self.layers(x)
        return out


class CalcNet(nn.Module):
    """The auto-encoder: :class:`CalcEncoder`, then fully connected layers to the HOG target."""

    def __init__(self, config: CalcConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = CalcEncoder(config)
        self.decoder = nn.Sequential(
            nn.Linear(config.descriptor_dim, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, HOG_DIM),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the predicted HOG (``N x HOG_DIM``) of ``N x 1 x 120 x 160`` images."""
        out: torch.Tensor = self.decoder(self.encoder(x).flatten(1))
        return out


def to_gray(images: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Return ``N x H x W`` grayscale of ``N x H x W x 3`` RGB uint8 images."""
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8:
        raise ValueError(f"expected N x H x W x 3 uint8 RGB images, got {images.dtype} {images.shape}")
    if len(images) == 0:
        return np.zeros(images.shape[:3], dtype=np.uint8)
    return np.stack([cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images])


def gray_tensor(grays: npt.NDArray[np.uint8], device: str | torch.device = "cpu") -> torch.Tensor:
    """Return ``N x 1 x H x W`` float32 in [0, 1] of uint8 grayscale images."""
    return torch.from_numpy(np.ascontiguousarray(grays)).to(device).unsqueeze(1).float().div_(255.0)


class CalcDescriber:
    """A trained Calc encoder: keyframes in, 1064-d L2-normalised descriptors out.

    Args:
        encoder: the trained encoder.
        config: its shape.
        meta: what its training recorded.
        device: torch device.
        batch_size: images per forward pass.
    """

    name = "calc"

    def __init__(
        self,
        encoder: CalcEncoder,
        config: CalcConfig,
        meta: dict[str, Any] | None = None,
        *,
        device: str = "cpu",
        batch_size: int = 64,
    ) -> None:
        self.encoder = encoder.to(device).eval()
        self.config = config
        self.meta = dict(meta or {})
        self.device = device
        self.batch_size = batch_size

    def describe(self, images: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Return ``N x 1064`` L2-normalised descriptors of ``N x 120 x 160 x 3`` uint8 RGB images."""
        if images.shape[1:3] != (INPUT_SIZE[1], INPUT_SIZE[0]):
            raise ValueError(f"expected {INPUT_SIZE[1]} x {INPUT_SIZE[0]} images, got {images.shape[1:3]}")
        grays = to_gray(images)
        out = np.zeros((len(grays), self.config.descriptor_dim), dtype=np.float32)
        with torch.inference_mode():
            for start in range(0, len(grays), self.batch_size):
                batch = gray_tensor(grays[start : start + self.batch_size], self.device)
                features = self.encoder(batch).flatten(1)
                features = nn.functional.normalize(features, dim=1)
                out[start : start + len(batch)] = features.cpu().numpy()
        return out

    def to_checkpoint(self, *, half: bool = True) -> dict[str, Any]:
        """Return the checkpoint dict (the encoder's weights, float16 when ``half``)."""
        state = {
            k: (v.half() if half and v.is_floating_point() else v).cpu().clone()
            for k, v in self.encoder.state_dict().items()
        }
        return {"model": "calc", "config": asdict(self.config), "state_dict": state, "meta": self.meta}

    @classmethod
    def from_checkpoint(cls, checkpoint: dict[str, Any], *, device: str = "cpu") -> CalcDescriber:
        """Build the describer of a :meth:`to_checkpoint` dict.

        Raises:
            ValueError: if the dict is not a Calc checkpoint or its weights do not fit its config.
        """
        if checkpoint.get("model") != "calc":
            raise ValueError(f"not a calc checkpoint (model {checkpoint.get('model')!r})")
        config = CalcConfig(**checkpoint["config"])
        encoder = CalcEncoder(config)
        state = {k: v.float() if v.is_floating_point() else v for k, v in checkpoint["state_dict"].items()}
        try:
            encoder.load_state_dict(state)
        except RuntimeError as exc:
            raise ValueError(f"calc weights do not fit their config {config}: {exc}") from exc
        return cls(encoder, config, dict(checkpoint.get("meta", {})), device=device)
