"""ORB keypoints and binary descriptors (OpenCV), compared with the Hamming distance."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from loopgnn_ros.core.features.base import empty_features, truncate_features
from loopgnn_ros.core.image import to_gray
from loopgnn_ros.core.types import Features

__all__ = ["OrbExtractor", "keypoints_to_features"]


def keypoints_to_features(
    keypoints: Sequence[cv2.KeyPoint],
    descriptors: np.ndarray | None,
    image: np.ndarray,
    dim: int,
    dtype: type,
) -> Features:
    """Convert OpenCV keypoints and descriptors to Features, best response first."""
    height, width = image.shape[:2]
    if descriptors is None or len(keypoints) == 0:
        return empty_features(width, height, dim, dtype)
    scores = np.array([kp.response for kp in keypoints], dtype=np.float32)
    order = np.argsort(-scores, kind="stable")
    points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
    return Features(
        keypoints=np.ascontiguousarray(points[order]),
        descriptors=np.ascontiguousarray(descriptors[order].astype(dtype, copy=False)),
        scores=np.ascontiguousarray(scores[order]),
        image_size=(int(width), int(height)),
    )


class OrbExtractor:
    """ORB on the grayscale image: uint8 ``[N x 32]`` packed binary descriptors, Hamming metric."""

    name = "orb"
    descriptor_dim = 32
    metric = "hamming"

    def __init__(self, *, max_keypoints: int = 2048, device: str = "cpu") -> None:
        self.max_keypoints = max_keypoints
        self._orb = cv2.ORB.create(nfeatures=max_keypoints)

    def extract(self, image: np.ndarray) -> Features:
        """Return the ORB features of one uint8 RGB (or mono) image."""
        gray = to_gray(image)
        keypoints, descriptors = self._orb.detectAndCompute(gray, None)
        feats = keypoints_to_features(keypoints, descriptors, gray, self.descriptor_dim, np.uint8)
        return truncate_features(feats, self.max_keypoints)

    def extract_batch(self, images: Sequence[np.ndarray]) -> list[Features]:
        """Return the ORB features of each image."""
        return [self.extract(image) for image in images]
