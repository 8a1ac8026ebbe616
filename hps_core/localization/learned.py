"""Learned features and matching from kornia, built here from the user's weights files.

kornia's ``from_pretrained`` and ``LightGlue("superpoint")`` download their weights, which
fails behind a firewall and on this product's test machines. So each model is built with
random weights and then loaded from the official file in the weights folder
(:mod:`hps_core.localization.weights`), in the format its authors publish:

- ``disk``: kornia's DISK; ``depth-save.pth`` (the state dict under ``"extractor"``).
- ``aliked``: kornia's ALIKED-N16; ``aliked-n16.pth`` (a state dict).
- ``lightglue``: kornia's LightGlue for the database's extractor (superpoint, disk or
  aliked); ``<extractor>_lightglue.pth``, whose old key names are renamed as LightGlue's
  own loader does.

On a CPU these are slow next to SIFT: a LightGlue pass per image pair costs about as much
as all the rest of a frame's localization.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch  # this module is imported only where learned features run  # noqa: TID253

from hps_core.errors import InputError
from hps_core.localization.keypoints import Features
from hps_core.localization.weights import load_torch_weights, weights_file


def _into(model: torch.nn.Module, state: dict, path: Path) -> torch.nn.Module:
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise InputError(path, f"weights of another model ({str(exc).splitlines()[0]})") from None
    return model.eval()


def _rgb_tensor(image: np.ndarray) -> torch.Tensor:
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div(255.0)[None]


def _features(image: np.ndarray, xy: torch.Tensor, desc: torch.Tensor, scores: torch.Tensor, limit: int) -> Features:
    order = torch.argsort(-scores.float(), stable=True)[:limit]
    desc = torch.nn.functional.normalize(desc[order].float(), dim=1)
    return Features(
        xy[order].float().numpy().astype(np.float32),
        desc.numpy().astype(np.float32),
        scores[order].float().numpy(),
        (image.shape[1], image.shape[0]),
    )


class DiskExtractor:
    """DISK (Tyszkiewicz et al. 2020): 128-D descriptors, keypoints from a U-Net heatmap."""

    name = "disk"
    WEIGHTS = "depth-save.pth"

    def __init__(self, max_keypoints: int = 4096, nms_window: int = 5, weights_dir: str = "", model=None):
        from kornia.feature import DISK  # kornia: heavy  # noqa: PLC0415

        self.conf = {"max_keypoints": int(max_keypoints), "nms_window": int(nms_window)}
        if model is None:
            path = weights_file(self.WEIGHTS, weights_dir)
            model = _into(DISK(), load_torch_weights(path, "DISK", "extractor"), path)
        self.model = model.eval()

    @torch.inference_mode()
    def __call__(self, image: np.ndarray) -> Features:
        out = self.model(
            _rgb_tensor(image),
            n=self.conf["max_keypoints"],
            window_size=self.conf["nms_window"],
            score_threshold=0.0,
            pad_if_not_divisible=True,
        )[0]
        return _features(image, out.keypoints, out.descriptors, out.detection_scores, self.conf["max_keypoints"])


class AlikedExtractor:
    """ALIKED-N16 (Zhao et al. 2023): 128-D descriptors from deformable convolutions."""

    name = "aliked"
    WEIGHTS = "aliked-n16.pth"

    def __init__(
        self,
        max_keypoints: int = 4096,
        detection_threshold: float = 0.2,
        nms_radius: int = 2,
        weights_dir: str = "",
        model=None,
    ):
        from kornia.feature import ALIKED  # kornia: heavy  # noqa: PLC0415

        self.conf = {
            "max_keypoints": int(max_keypoints),
            "detection_threshold": float(detection_threshold),
            "nms_radius": int(nms_radius),
        }
        if model is None:
            net = ALIKED("aliked-n16", max_keypoints, detection_threshold, nms_radius)
            path = weights_file(self.WEIGHTS, weights_dir)
            model = _into(net, load_torch_weights(path, "ALIKED"), path)
        self.model = model.eval()

    @torch.inference_mode()
    def __call__(self, image: np.ndarray) -> Features:
        out = self.model(_rgb_tensor(image))[0]
        return _features(image, out.keypoints, out.descriptors, out.keypoint_scores, self.conf["max_keypoints"])


LIGHTGLUE_FEATURES = ("superpoint", "disk", "aliked")


def build_lightglue(features: str, **conf) -> torch.nn.Module:
    """kornia's LightGlue with the architecture for ``features`` and random weights."""
    from kornia.feature import LightGlue  # kornia: heavy  # noqa: PLC0415

    preset = {k: v for k, v in LightGlue.features[features].items() if k != "weights"}
    return LightGlue(features=None, **{**preset, "flash": False, **conf})


def lightglue_state(path: Path, n_layers: int = 9) -> dict:
    """The state dict of a LightGlue weights file, its old key names renamed as LightGlue's
    loader does (``self_attn.N`` -> ``transformers.N.self_attn``, the same for cross_attn)."""
    state = load_torch_weights(path, "LightGlue")
    renamed = {}
    for key, value in state.items():
        for i in range(n_layers):
            for part in ("self_attn", "cross_attn"):
                if key.startswith(f"{part}.{i}."):
                    key = f"transformers.{i}.{part}." + key[len(f"{part}.{i}.") :]
        renamed[key] = value
    return renamed


class LightGlueMatcher:
    """LightGlue (Lindenberger et al. 2023) between the keypoints and descriptors of two images.

    Called as ``match(query, database)`` with two :class:`Features` that carry their image
    ``size``; returns (K, 2) int64 [query row, database row] pairs scoring above
    ``filter_threshold``."""

    name = "lightglue"
    takes_features = True

    def __init__(self, extractor: str, filter_threshold: float = 0.1, weights_dir: str = "", model=None):
        if extractor not in LIGHTGLUE_FEATURES:
            raise InputError(
                "matcher",
                f"lightglue matches {', '.join(LIGHTGLUE_FEATURES)} features; this database holds {extractor} features",
            )
        self.conf = {"features": extractor, "filter_threshold": float(filter_threshold)}
        if model is None:
            path = weights_file(f"{extractor}_lightglue.pth", weights_dir)
            model = _into(build_lightglue(extractor), lightglue_state(path), path)
        model.conf.filter_threshold = float(filter_threshold)
        self.model = model.eval()

    @staticmethod
    def _side(f: Features) -> dict:
        size = np.asarray(f.size, np.float32)
        if len(f):  # LightGlue refuses a keypoint outside the image
            size = np.maximum(size, f.keypoints.max(0) + 1)
        return {
            "keypoints": torch.from_numpy(f.keypoints.astype(np.float32))[None],
            "descriptors": torch.from_numpy(np.asarray(f.descriptors, np.float32))[None],
            "image_size": torch.from_numpy(size)[None],
        }

    @torch.inference_mode()
    def __call__(self, query: Features, database: Features) -> np.ndarray:
        if len(query) == 0 or len(database) == 0:
            return np.zeros((0, 2), np.int64)
        out = self.model({"image0": self._side(query), "image1": self._side(database)})
        return out["matches"][0].numpy().astype(np.int64).reshape(-1, 2)
