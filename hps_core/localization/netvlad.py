"""NetVLAD image retrieval (Arandjelovic et al. 2016): a learned global descriptor.

Our own small torch module with the layout of hloc's ``netvlad`` extractor, so that the
official checkpoint loads onto it: the convolutional part of VGG16 up to conv5_3 (no
ReLU after it), each conv5_3 feature L2-normalized, the NetVLAD layer (64 clusters of the
512-D features: soft assignment, residuals to the centres summed per cluster, each sum
L2-normalized, the 32768-D concatenation L2-normalized), then the whitening (PCA) layer
to 4096-D and a last L2 normalization. The image enters in [0, 255] minus the
checkpoint's mean colour.

Checkpoints read by :func:`load_netvlad`:

- ``.mat``: the MatConvNet network exported as plain structs (``net_class2struct.m`` of
  uzh-rpg/netvlad_tf_open), the file hloc downloads: ``Pitts30K_struct.mat`` from
  https://cvg-data.inf.ethz.ch/hloc/netvlad/Pitts30K_struct.mat (VGG16 trained on
  Pittsburgh 30k). It is parsed as hloc parses it: ``net.layers[i].weights`` of the 13
  conv layers ({S x S x IN x OUT, OUT}), layer 30 (``vlad_core``: assignment weights
  D x K and the centres, stored negated), layer 33 (``WPCA``: 1 x 1 x 32768 x 4096 and
  its bias) and the mean colour ``net.meta.normalization.averageImage`` at pixel (0, 0).
- ``.pth`` / ``.pt``: a state dict of :class:`NetVLAD` itself
  (``torch.save(model.state_dict(), path)``), which carries the mean colour as the
  ``mean`` buffer.

:class:`NetVLADRetrieval` reads ``Pitts30K_struct.mat`` from the weights folder
(:mod:`hps_core.localization.weights`); a missing file is an input error that names it and
its download address. VGG16 is heavy: at the default 1024 px longer side one image costs
about 240 GFLOP, seconds per image on a CPU (about 6 s for 1024 x 768 on one core, measured
as 1.5 s for 512 x 384).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch  # NetVLAD runs in torch; this module is imported only when it is used  # noqa: TID253
import torch.nn.functional as F  # noqa: TID253
from scipy.io import loadmat
from torch import nn  # noqa: TID253

from hps_core.errors import InputError, require_file
from hps_core.localization.features import resize_max_side
from hps_core.localization.weights import WEIGHTS, load_torch_weights, weights_file

CHECKPOINT = "Pitts30K_struct.mat"
FEATURE_DIM = 512  # conv5_3 channels
CLUSTERS = 64
OUTPUT_DIM = 4096
# VGG16's ImageNet mean colour (RGB, 0-255): the default of a module with random weights;
# a checkpoint brings its own.
IMAGENET_MEAN = (123.68, 116.779, 103.939)

# VGG16's convolutional part: output channels of each 3x3 conv (each followed by a ReLU),
# "M" a 2x2 max pooling. Built in this order, module i of the backbone is MatConvNet's
# layer i (conv, relu, ..., pool, ...) up to conv5_3, layer 28.
_VGG16_CONV5 = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512)
_VLAD_LAYER = 30  # MatConvNet index of the NetVLAD layer (vlad_core)
_WHITEN_LAYER = 33  # MatConvNet index of the whitening layer (WPCA)


def _vgg16_to_conv5_3() -> nn.Sequential:
    """VGG16's conv layers, ReLUs and poolings up to conv5_3, without conv5_3's ReLU."""
    modules: list[nn.Module] = []
    channels = 3
    for spec in _VGG16_CONV5:
        if spec == "M":
            modules.append(nn.MaxPool2d(kernel_size=2, stride=2))
        else:
            modules += [nn.Conv2d(channels, spec, kernel_size=3, padding=1), nn.ReLU(inplace=True)]
            channels = spec
    return nn.Sequential(*modules[:-1])


class VLADPooling(nn.Module):
    """The NetVLAD layer: (B, D, N) unit features -> (B, D * K) intra- and L2-normalized VLAD.

    ``assign`` scores each feature against the K clusters (a 1x1 convolution without bias,
    softmax over the clusters); ``centres`` is (D, K). The output is the (D, K) matrix of
    weighted residual sums flattened row-major, as hloc flattens it (the whitening layer's
    input order)."""

    def __init__(self, dim: int = FEATURE_DIM, clusters: int = CLUSTERS):
        super().__init__()
        self.assign = nn.Conv1d(dim, clusters, kernel_size=1, bias=False)
        self.centres = nn.Parameter(torch.empty(dim, clusters))
        nn.init.xavier_uniform_(self.centres)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        soft = F.softmax(self.assign(features), dim=1)  # (B, K, N)
        # sum_n a_kn (x_n - c_k) = sum_n a_kn x_n - c_k sum_n a_kn, without the (B, D, K, N) residuals
        residuals = torch.einsum("bkn,bdn->bdk", soft, features) - self.centres * soft.sum(dim=2).unsqueeze(1)
        residuals = F.normalize(residuals, dim=1)  # intra-normalization, per cluster
        return F.normalize(residuals.flatten(1), dim=1)


class NetVLAD(nn.Module):
    """VGG16-NetVLAD with whitening: (B, 3, H, W) RGB in [0, 1] -> (B, 4096) unit vectors.

    Random weights until a checkpoint is loaded (:func:`load_netvlad`); the ``mean`` buffer
    is the checkpoint's mean colour in 0-255, subtracted from the image scaled to 0-255."""

    def __init__(self):
        super().__init__()
        self.backbone = _vgg16_to_conv5_3()
        self.vlad = VLADPooling(FEATURE_DIM, CLUSTERS)
        self.whiten = nn.Linear(FEATURE_DIM * CLUSTERS, OUTPUT_DIM)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN, dtype=torch.float32))
        for layer in self.backbone:
            if isinstance(layer, nn.Conv2d):  # VGG's own initialization, for random weights
                nn.init.kaiming_normal_(layer.weight, mode="fan_out", nonlinearity="relu")
                nn.init.zeros_(layer.bias)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"NetVLAD expects a (B, 3, H, W) image, got {tuple(image.shape)}")
        x = torch.clamp(image * 255.0, 0.0, 255.0) - self.mean.view(1, 3, 1, 1)
        features = self.backbone(x).flatten(2)  # (B, 512, N)
        features = F.normalize(features, dim=1)  # each location's descriptor to unit length
        return F.normalize(self.whiten(self.vlad(features)), dim=1)


def _conv_indices() -> list[int]:
    """Backbone (and MatConvNet layer) indices of the 13 conv layers: each conv is followed
    by its ReLU, each pooling stands alone."""
    indices, i = [], 0
    for spec in _VGG16_CONV5:
        if spec != "M":
            indices.append(i)
        i += 1 if spec == "M" else 2
    return indices


def _mat_weights(path: Path, layers, index: int, count: int) -> list[np.ndarray]:
    """The first ``count`` arrays of MatConvNet layer ``index``'s ``weights`` cell."""
    layer = layers[index]
    label = f"layer {index} ({getattr(layer, 'name', '?')})"
    weights = getattr(layer, "weights", None)
    if weights is None:
        raise InputError(path, f"NetVLAD struct file: {label} has no weights")
    weights = list(weights) if isinstance(weights, (list, tuple)) or weights.dtype == object else [weights]
    if len(weights) < count:
        raise InputError(path, f"NetVLAD struct file: {label} has {len(weights)} weight arrays, expected {count}")
    return [np.asarray(w, dtype=np.float32) for w in weights[:count]]


def _mat_mean(normalization) -> np.ndarray:
    """The mean colour of ``averageImage``: its pixel (0, 0) as hloc reads it (H x W x 3; a
    1 x 1 x 3 image squeezed to (3,) is taken whole)."""
    average = np.asarray(normalization.averageImage, dtype=np.float32)
    if average.shape[-1:] != (3,):
        raise ValueError(f"averageImage has shape {average.shape}, expected (..., 3)")
    return average.reshape(-1, 3)[0]


def _state_from_mat(path: Path) -> dict[str, torch.Tensor]:
    """The :class:`NetVLAD` state dict of a MatConvNet struct file, converted as hloc does."""
    try:
        mat = loadmat(path, struct_as_record=False, squeeze_me=True)
    except Exception as exc:  # a damaged or foreign file: scipy raises many kinds
        raise InputError(path, f"not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    try:
        net = mat["net"]
        layers = np.atleast_1d(net.layers)
        if len(layers) <= _WHITEN_LAYER:
            raise InputError(
                path, f"NetVLAD struct file has {len(layers)} layers, expected at least {_WHITEN_LAYER + 1}"
            )
        state: dict[str, torch.Tensor] = {}
        for i in _conv_indices():
            w, b = _mat_weights(path, layers, i, 2)  # S x S x IN x OUT, OUT
            if w.ndim != 4:
                raise InputError(path, f"NetVLAD struct file: layer {i} conv weights have shape {w.shape}")
            state[f"backbone.{i}.weight"] = torch.from_numpy(w).permute(3, 2, 0, 1)
            state[f"backbone.{i}.bias"] = torch.from_numpy(b.reshape(-1))
        assign, centres = _mat_weights(path, layers, _VLAD_LAYER, 2)  # D x K each (squeezed from 1 x 1 x D x K)
        state["vlad.assign.weight"] = torch.from_numpy(assign.squeeze()).T.unsqueeze(-1)  # K x D x 1
        state["vlad.centres"] = -torch.from_numpy(centres.squeeze())  # MatConvNet stores -centres
        w, b = _mat_weights(path, layers, _WHITEN_LAYER, 2)  # (1 x 1 x) IN x OUT, OUT
        state["whiten.weight"] = torch.from_numpy(w.squeeze()).T
        state["whiten.bias"] = torch.from_numpy(b.reshape(-1))
        state["mean"] = torch.from_numpy(_mat_mean(net.meta.normalization))
    except InputError:
        raise
    except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(path, f"not a NetVLAD MatConvNet struct file ({type(exc).__name__}: {exc})") from None
    return state


def _state_from_torch(path: Path) -> dict[str, torch.Tensor]:
    state = load_torch_weights(path, "NetVLAD")
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(path, "not a state dict of tensors (save one with torch.save(model.state_dict(), path))")
    return state


def _check_state(path: Path, state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    """An input error naming the missing, unexpected and wrongly shaped tensors of ``state``."""
    problems = [
        f"{k} has shape {tuple(state[k].shape)}, expected {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    problems += [f"unexpected {k}" for k in state if k not in expected]
    problems += [f"missing {k}" for k in expected if k not in state]
    if problems:
        more = f" and {len(problems) - 5} more" if len(problems) > 5 else ""
        raise InputError(path, f"not a VGG16-NetVLAD checkpoint: {'; '.join(problems[:5])}{more}")


def load_netvlad(path: str | os.PathLike) -> NetVLAD:
    """The :class:`NetVLAD` module of checkpoint ``path`` (``.mat`` struct file, or ``.pth`` /
    ``.pt`` state dict), in eval mode on the CPU. An input error for a missing, unreadable or
    wrongly shaped file."""
    path = Path(path)
    if not (path.is_file() and path.stat().st_size > 0):
        if path.name in WEIGHTS:  # a registered file: the error names its download address
            weights_file(path.name, str(path.parent))
        require_file(path)
    suffix = path.suffix.lower()
    if suffix == ".mat":
        state = _state_from_mat(path)
    elif suffix in (".pth", ".pt"):
        state = _state_from_torch(path)
    else:
        raise InputError(
            path, "unknown NetVLAD checkpoint format: expected a .mat struct file or a .pth / .pt state dict"
        )
    with torch.device("meta"):  # no random initialization of 150 M weights only to overwrite them
        model = NetVLAD()
    _check_state(path, state, model.state_dict())
    state = {k: v.detach().to(torch.float32).contiguous() for k, v in state.items()}
    model.load_state_dict(state, assign=True)
    return model.eval()


class NetVLADRetrieval:
    """The NetVLAD global descriptor of one image: ``__call__(rgb) -> (4096,)`` float32 unit vector.

    ``model`` (e.g. random weights in tests) is used as given; without it the official
    ``Pitts30K_struct.mat`` is read from the weights folder ``weights_dir`` (see
    :func:`hps_core.localization.weights.weights_dir`). Images are shrunk so that their
    longer side is at most ``max_side`` (hloc's ``resize_max``, OpenCV's area filter)."""

    name = "netvlad"

    def __init__(self, weights_dir: str = "", max_side: int = 1024, model: NetVLAD | None = None):
        self.conf = {"max_side": int(max_side)}
        self.model = model if model is not None else load_netvlad(weights_file(CHECKPOINT, weights_dir))

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        image = np.asarray(rgb)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim == 2:
            image = np.repeat(image[:, :, None], 3, axis=2)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"NetVLAD expects an (H, W, 3) or (H, W) uint8 image, got {image.shape} {image.dtype}")
        image, _ = resize_max_side(image, self.conf["max_side"])
        device = next(self.model.parameters()).device
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1)[None].float() / 255.0
            return self.model(x)[0].float().cpu().numpy()
