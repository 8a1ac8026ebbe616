"""Image retrieval without a learned model: VLAD over the local descriptors.

VLAD (Jegou et al. 2010, with the intra-normalization of Arandjelovic and Zisserman
2013): each descriptor is assigned to its nearest codeword, the residuals to the
codeword are summed per codeword, each sum is L2-normalized, and the concatenation is
L2-normalized again. The codebook is trained with k-means on the database's own
descriptors, so nothing is downloaded.

The learned alternative is NetVLAD (:mod:`hps_core.localization.netvlad`, the user's
weights file), which describes the image itself. :data:`RETRIEVALS` names both; the
database records which one described its images, and the localizer describes its frames
the same way (:func:`frame_describer`).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from hps_core.errors import InputError

# name -> what it describes: the local descriptors (vlad) or the image (netvlad)
RETRIEVALS = {"vlad": "descriptors", "netvlad": "image"}


def image_describer(name: str, weights_dir: str = "", **conf) -> Callable[[np.ndarray], np.ndarray]:
    """The global descriptor of an (H, W, 3) image by retrieval ``name``, for those that
    describe the image (``RETRIEVALS[name] == "image"``)."""
    if RETRIEVALS.get(name) != "image":
        raise InputError("retrieval", f"unknown image retrieval {name!r} (known: netvlad)")
    from hps_core.localization.netvlad import NetVLADRetrieval  # torch: heavy  # noqa: PLC0415

    return NetVLADRetrieval(weights_dir, **conf)


def frame_describer(retrieval: dict, codebook: np.ndarray, weights_dir: str = "") -> Callable:
    """``describe(image, features) -> (G,)`` of a database's ``retrieval`` record
    ({"name", **conf}): VLAD of the features with the database's codebook, or the image's
    NetVLAD vector."""
    conf = dict(retrieval)
    name = conf.pop("name", "vlad")
    if name not in RETRIEVALS:
        raise InputError("retrieval", f"unknown retrieval {name!r} (known: {', '.join(RETRIEVALS)})")
    if RETRIEVALS[name] == "descriptors":
        return lambda image, feats: vlad(feats.descriptors, codebook)
    describe = image_describer(name, weights_dir, **conf)
    return lambda image, feats: describe(image)


def train_codebook(descriptors: np.ndarray, size: int = 64, seed: int = 0, max_samples: int = 200_000) -> np.ndarray:
    """(size, D) float32 k-means centres of a random sample of (N, D) descriptors."""
    descriptors = np.asarray(descriptors, dtype=np.float32)
    if len(descriptors) < size:
        raise ValueError(f"{len(descriptors)} descriptors cannot train a codebook of {size} words")
    rng = np.random.default_rng(seed)
    if len(descriptors) > max_samples:
        descriptors = descriptors[rng.choice(len(descriptors), max_samples, replace=False)]
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, _, centres = cv2.kmeans(descriptors, size, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    return centres.astype(np.float32)


def vlad(descriptors: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """(K * D,) float32 intra-normalized VLAD of (N, D) descriptors; zeros for N = 0."""
    k, dim = codebook.shape
    out = np.zeros((k, dim), np.float32)
    if len(descriptors):
        desc = np.asarray(descriptors, dtype=np.float32)
        # argmin |d - c|^2 = argmax (d.c - |c|^2 / 2)
        word = np.argmax(desc @ codebook.T - 0.5 * (codebook * codebook).sum(1), axis=1)
        np.add.at(out, word, desc - codebook[word])
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    flat = out.ravel()
    return flat / max(float(np.linalg.norm(flat)), 1e-12)


def top_k(query: np.ndarray, database: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` rows of (M, G) ``database`` most similar to the (G,) query, best first."""
    scores = database.astype(np.float32) @ query.astype(np.float32)
    k = min(k, len(scores))
    best = np.argpartition(-scores, k - 1)[:k]
    return best[np.argsort(-scores[best], kind="stable")]
