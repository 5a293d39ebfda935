"""SIFT keypoints and descriptors (OpenCV), compared with the Euclidean distance."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from loopgnn_ros.core.features.base import truncate_features
from loopgnn_ros.core.features.orb import keypoints_to_features
from loopgnn_ros.core.image import to_gray
from loopgnn_ros.core.types import Features

__all__ = ["SiftExtractor"]


class SiftExtractor:
    """SIFT on the grayscale image: float32 ``[N x 128]`` descriptors, Euclidean metric."""

    name = "sift"
    descriptor_dim = 128
    metric = "euclidean"

    def __init__(self, *, max_keypoints: int = 2048, device: str = "cpu") -> None:
        self.max_keypoints = max_keypoints
        self._sift = cv2.SIFT.create(nfeatures=max_keypoints)

    def extract(self, image: np.ndarray) -> Features:
        """Return the SIFT features of one uint8 RGB (or mono) image."""
        gray = to_gray(image)
        keypoints, descriptors = self._sift.detectAndCompute(gray, None)
        feats = keypoints_to_features(keypoints, descriptors, gray, self.descriptor_dim, np.float32)
        return truncate_features(feats, self.max_keypoints)

    def extract_batch(self, images: Sequence[np.ndarray]) -> list[Features]:
        """Return the SIFT features of each image."""
        return [self.extract(image) for image in images]
