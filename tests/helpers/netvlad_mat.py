"""A NetVLAD module's weights as the MatConvNet struct file that hloc downloads and parses."""

import numpy as np
import torch


def matconvnet_struct(model) -> dict:
    """The model's weights in the layout of the MatConvNet struct file hloc parses: the
    VGG layers 0-28, 29 preL2, 30 vlad_core, 31 intra-normalization, 32 postL2, 33 WPCA,
    34 finalL2; conv weights S x S x IN x OUT, NetVLAD D x K with the centres negated."""
    names = ["preL2", "vlad_core", "vlad_intranorm", "postL2", "WPCA", "finalL2"]
    state = {k: v.detach().numpy() for k, v in model.state_dict().items()}

    def layer(name, kind, *weights):
        cell = np.empty(len(weights), dtype=object)
        for i, w in enumerate(weights):
            cell[i] = w.astype(np.float32)
        return {"name": name, "type": kind, "weights": cell}

    layers = []
    for i, module in enumerate(model.backbone):
        if isinstance(module, torch.nn.Conv2d):
            w = state[f"backbone.{i}.weight"].transpose(2, 3, 1, 0)  # OUT x IN x S x S -> S x S x IN x OUT
            layers.append(layer(f"conv{i}", "conv", w, state[f"backbone.{i}.bias"]))
        else:
            layers.append(layer(f"x{i}", "relu" if isinstance(module, torch.nn.ReLU) else "pool"))
    for name in names:
        layers.append(layer(name, "custom"))
    assign = state["vlad.assign.weight"][:, :, 0].T  # K x D x 1 -> D x K
    layers[30] = layer("vlad_core", "custom", assign[None, None], -state["vlad.centres"])
    layers[33] = layer("WPCA", "conv", state["whiten.weight"].T[None, None], state["whiten.bias"])
    cells = np.empty(len(layers), dtype=object)
    for i, entry in enumerate(layers):
        cells[i] = entry
    # A mean image whose pixel (0, 0) is the mean colour (hloc reads that pixel).
    average = np.full((4, 4, 3), 50.0, np.float32)
    average[0, 0] = state["mean"]
    return {"net": {"layers": cells, "meta": {"normalization": {"averageImage": average}}}}
