"""SuperPoint (DeTone, Malisiewicz and Rabinovich 2018): keypoints and 256-D descriptors from
one small fully convolutional network, as used by HPS's paper through hloc.

:class:`SuperPointNet` has the layer names of Magic Leap's release, so its
``superpoint_v1.pth`` (a plain state dict) loads as it is. The post-processing follows
the SuperGlue repository's: a softmax over the 65 channels of each 8x8 cell (the last is
"no keypoint"), the cells unfolded to a full-resolution heatmap, non-maximum suppression
by max-pooling (``nms_radius``), keypoints within ``remove_borders`` of the edge dropped,
a ``keypoint_threshold`` on the score, the ``max_keypoints`` strongest kept, and each
keypoint's descriptor sampled bilinearly from the coarse descriptor map and L2-normalized.

The weights are Magic Leap's, under a non-commercial licence, and are not shipped: the
extractor reads ``superpoint_v1.pth`` from the weights folder
(:mod:`hps_core.localization.weights`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch  # this module is imported only where learned features run  # noqa: TID253
import torch.nn.functional as F  # noqa: TID253
from torch import nn  # noqa: TID253

from hps_core.errors import InputError
from hps_core.localization.keypoints import Features, to_gray
from hps_core.localization.weights import load_torch_weights, weights_file

WEIGHTS = "superpoint_v1.pth"


class SuperPointNet(nn.Module):
    """The SuperPoint network: a VGG-style encoder (three 2x poolings) and two heads, the
    detector's 65 channels per 8x8 cell and the 256-D descriptor map."""

    def __init__(self) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = 64, 64, 128, 128, 256

        def conv(cin, cout, k=3):
            return nn.Conv2d(cin, cout, kernel_size=k, stride=1, padding=k // 2)

        self.conv1a, self.conv1b = conv(1, c1), conv(c1, c1)
        self.conv2a, self.conv2b = conv(c1, c2), conv(c2, c2)
        self.conv3a, self.conv3b = conv(c2, c3), conv(c3, c3)
        self.conv4a, self.conv4b = conv(c3, c4), conv(c4, c4)
        self.convPa, self.convPb = conv(c4, c5), conv(c5, 65, k=1)
        self.convDa, self.convDb = conv(c4, c5), conv(c5, 256, k=1)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, H/8, W/8, 65)-cell scores as a (B, H', W') heatmap and the (B, 256, H/8, W/8)
        unit descriptor map of a (B, 1, H, W) gray image in [0, 1]."""
        x = image
        for a, b in (
            (self.conv1a, self.conv1b),
            (self.conv2a, self.conv2b),
            (self.conv3a, self.conv3b),
            (self.conv4a, self.conv4b),
        ):
            x = F.relu(b(F.relu(a(x))))
            if a is not self.conv4a:
                x = F.max_pool2d(x, 2, 2)
        cells = F.softmax(self.convPb(F.relu(self.convPa(x))), dim=1)[:, :-1]
        bsz, _, hc, wc = cells.shape
        heat = cells.permute(0, 2, 3, 1).reshape(bsz, hc, wc, 8, 8).permute(0, 1, 3, 2, 4).reshape(bsz, hc * 8, wc * 8)
        desc = F.normalize(self.convDb(F.relu(self.convDa(x))), p=2, dim=1)
        return heat, desc


def load_superpoint(path: Path) -> SuperPointNet:
    """A :class:`SuperPointNet` in evaluation mode with the state dict in ``path``."""
    net = SuperPointNet()
    try:
        net.load_state_dict(load_torch_weights(path, "SuperPoint"))
    except RuntimeError as exc:
        raise InputError(path, f"not SuperPoint weights ({str(exc).splitlines()[0]})") from None
    return net.eval()


def _nms(scores: torch.Tensor, radius: int) -> torch.Tensor:
    """Scores that are the maximum of their (2 radius + 1)^2 window, others zero (SuperGlue's
    two rounds of suppression around the kept maxima)."""

    def pool(x):
        return F.max_pool2d(x, kernel_size=2 * radius + 1, stride=1, padding=radius)

    zeros = torch.zeros_like(scores)
    keep = scores == pool(scores)
    for _ in range(2):
        near = pool(keep.float()) > 0
        rest = torch.where(near, zeros, scores)
        keep = keep | ((rest == pool(rest)) & ~near)
    return torch.where(keep, scores, zeros)


class SuperPointExtractor:
    """SuperPoint keypoints and descriptors of one image (hloc's default configuration)."""

    name = "superpoint"

    def __init__(
        self,
        max_keypoints: int = 4096,
        nms_radius: int = 4,
        keypoint_threshold: float = 0.005,
        remove_borders: int = 4,
        weights_dir: str = "",
        net: SuperPointNet | None = None,
    ):
        self.conf = {
            "max_keypoints": int(max_keypoints),
            "nms_radius": int(nms_radius),
            "keypoint_threshold": float(keypoint_threshold),
            "remove_borders": int(remove_borders),
        }
        self.net = net.eval() if net is not None else load_superpoint(weights_file(WEIGHTS, weights_dir))

    @torch.inference_mode()
    def __call__(self, image: np.ndarray) -> Features:
        """Features of an (H, W, 3) RGB or (H, W) gray uint8 image."""
        gray = torch.from_numpy(np.ascontiguousarray(to_gray(image))).float().div(255.0)
        heat, desc = self.net(gray[None, None])
        heat = _nms(heat[:, None], self.conf["nms_radius"])[0, 0]
        b = self.conf["remove_borders"]
        hh, ww = heat.shape
        heat[:b] = heat[hh - b :] = 0
        heat[:, :b] = heat[:, ww - b :] = 0
        ys, xs = torch.nonzero(heat > self.conf["keypoint_threshold"], as_tuple=True)
        scores = heat[ys, xs]
        order = torch.argsort(-scores, stable=True)[: self.conf["max_keypoints"]]
        ys, xs, scores = ys[order], xs[order], scores[order]
        xy = torch.stack([xs, ys], dim=1).float()
        # SuperGlue's sampling: a keypoint's position in the 8x8-cell map, with the cells' centres at +3.5.
        grid = (xy - 3.5) / torch.tensor([wc * 8 - 4.5 for wc in (desc.shape[3], desc.shape[2])]) * 2 - 1
        sampled = F.grid_sample(desc, grid[None, None], mode="bilinear", align_corners=True)[0, :, 0].T
        sampled = F.normalize(sampled, p=2, dim=1)
        size = (gray.shape[1], gray.shape[0])
        return Features(xy.numpy().astype(np.float32), sampled.numpy().astype(np.float32), scores.numpy(), size)
