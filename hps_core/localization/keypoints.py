"""One image's local features (:class:`Features`), the type every extractor returns and
every matcher reads, and the gray image the extractors that want one take. Its own module
so that the learned extractors (:mod:`~hps_core.localization.superpoint`,
:mod:`~hps_core.localization.learned`) and the registry that names them
(:mod:`~hps_core.localization.features`) do not import each other."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) float32 pixels
    descriptors: np.ndarray  # (N, D) float32, unit L2 norm
    scores: np.ndarray  # (N,) float32 detector response, higher is stronger
    size: tuple[int, int] | None = None  # (width, height) of the image, for matchers that need it

    def __len__(self) -> int:
        return len(self.keypoints)

    def subset(self, keep: np.ndarray) -> Features:
        return Features(self.keypoints[keep], self.descriptors[keep], self.scores[keep], self.size)


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 of an RGB (H, W, 3) or gray image."""
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
