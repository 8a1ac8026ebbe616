"""Local features: keypoints and descriptors of one image.

The default extractor is OpenCV's SIFT with RootSIFT descriptors (Arandjelovic and
Zisserman 2012: L1-normalize, then square root; the dot product of two RootSIFT
descriptors is the Hellinger kernel of the SIFT histograms, which matches better than
SIFT's Euclidean distance). It needs no learned weights.

The learned extractors, registered in :data:`EXTRACTORS` by name beside ``sift``, are
SuperPoint (our own module, :mod:`hps_core.localization.superpoint`) and kornia's DISK and
ALIKED (:mod:`hps_core.localization.learned`); each reads its official weights from the
user's weights folder (:mod:`hps_core.localization.weights`). Any callable with a
``name``, a ``conf`` dict (what the database records) and ``__call__(image) -> Features``
plugs in the same way.

Keypoints use OpenCV pixel coordinates (pixel centres at integers). COLMAP puts pixel
centres at +0.5; :func:`to_colmap_pixels` converts at that boundary.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import cv2
import numpy as np

from hps_core.errors import InputError
from hps_core.localization.keypoints import Features, to_gray


class Extractor(Protocol):
    name: str
    conf: dict

    def __call__(self, image: np.ndarray) -> Features: ...


class SiftExtractor:
    """OpenCV SIFT, RootSIFT descriptors, the ``max_keypoints`` strongest kept."""

    name = "sift"

    def __init__(self, max_keypoints: int = 4096, contrast_threshold: float = 0.02, edge_threshold: float = 10.0):
        self.conf = {
            "max_keypoints": int(max_keypoints),
            "contrast_threshold": float(contrast_threshold),
            "edge_threshold": float(edge_threshold),
        }
        # A lower contrast threshold than OpenCV's 0.04: indoor scenes have large weakly textured
        # walls, and the max_keypoints cap keeps the strongest anyway.
        self._sift = cv2.SIFT_create(
            nfeatures=self.conf["max_keypoints"], contrastThreshold=contrast_threshold, edgeThreshold=edge_threshold
        )

    def __call__(self, image: np.ndarray) -> Features:
        """Features of an (H, W, 3) RGB or (H, W) gray uint8 image."""
        if image.ndim not in (2, 3) or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W) or (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
        gray = to_gray(image)
        size = (gray.shape[1], gray.shape[0])
        kps, desc = self._sift.detectAndCompute(gray, None)
        if not kps:
            empty = np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), np.zeros(0, np.float32)
            return Features(*empty, size)
        xy = np.array([k.pt for k in kps], dtype=np.float32)
        scores = np.array([k.response for k in kps], dtype=np.float32)
        # OpenCV may return a few more than nfeatures (ties), and duplicates for several orientations.
        order = np.argsort(-scores, kind="stable")[: self.conf["max_keypoints"]]
        desc = desc[order].astype(np.float32)
        desc /= np.maximum(desc.sum(axis=1, keepdims=True), 1e-12)
        return Features(xy[order], np.sqrt(desc), scores[order], size)


def _superpoint(**conf) -> Extractor:
    from hps_core.localization.superpoint import SuperPointExtractor  # torch: heavy  # noqa: PLC0415

    return SuperPointExtractor(**conf)


def _disk(**conf) -> Extractor:
    from hps_core.localization.learned import DiskExtractor  # kornia: heavy  # noqa: PLC0415

    return DiskExtractor(**conf)


def _aliked(**conf) -> Extractor:
    from hps_core.localization.learned import AlikedExtractor  # kornia: heavy  # noqa: PLC0415

    return AlikedExtractor(**conf)


# name -> factory(**conf, weights_dir="") -> extractor; the learned ones read their weights file
EXTRACTORS: dict[str, Callable[..., Extractor]] = {
    "sift": SiftExtractor,
    "superpoint": _superpoint,
    "disk": _disk,
    "aliked": _aliked,
}


def make_extractor(name: str, weights_dir: str = "", **conf) -> Extractor:
    """The extractor ``name`` with its configuration ``conf`` (its defaults where not given);
    a learned one reads its weights from ``weights_dir`` (see :mod:`hps_core.localization.weights`)."""
    if name not in EXTRACTORS:
        raise InputError("extractor", f"unknown feature extractor {name!r} (known: {', '.join(EXTRACTORS)})")
    if name != "sift":
        conf["weights_dir"] = weights_dir
    try:
        return EXTRACTORS[name](**conf)
    except TypeError as exc:  # a configuration key this extractor does not have
        raise InputError("extractor", f"{name}: {exc}") from None


def resize_max_side(image: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    """The image shrunk so that its longer side is at most ``max_side`` (never enlarged),
    and the factor from the returned image's pixels to the original's."""
    h, w = image.shape[:2]
    scale = max(h, w) / max_side
    if scale <= 1.0:
        return image, 1.0
    size = (int(round(w / scale)), int(round(h / scale)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return small, w / size[0]


def to_colmap_pixels(xy: np.ndarray) -> np.ndarray:
    """OpenCV pixel coordinates (centres at integers) to COLMAP's (centres at +0.5)."""
    return np.asarray(xy, dtype=np.float64) + 0.5
