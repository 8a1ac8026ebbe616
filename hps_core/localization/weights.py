"""Learned weights: files the user downloads once and names, never fetched at run time.

The official weights of SuperPoint, DISK, ALIKED, LightGlue and NetVLAD carry their own
licences (SuperPoint's is non-commercial), so none ships with HPS. Each learned
extractor, matcher or retrieval model reads its file from the weights folder:
``localize.weights_dir`` / ``map.weights_dir`` when set, else ``$HPS_WEIGHTS_DIR``, else
``~/.cache/hps/weights``. A missing file is an input error that names the file and where
to get it; ``scripts/fetch_weights.py`` downloads them on a machine with a network.
"""

from __future__ import annotations

import os
from pathlib import Path

from hps_core.errors import InputError

# file name -> (what it is, where to download it)
WEIGHTS: dict[str, tuple[str, str]] = {
    "superpoint_v1.pth": (
        "SuperPoint (Magic Leap, non-commercial licence)",
        "https://github.com/magicleap/SuperPointPretrainedNetwork/raw/master/superpoint_v1.pth",
    ),
    "depth-save.pth": (
        "DISK (depth-supervised)",
        "https://raw.githubusercontent.com/cvlab-epfl/disk/master/depth-save.pth",
    ),
    "aliked-n16.pth": ("ALIKED-N16", "https://github.com/Shiaoming/ALIKED/raw/main/models/aliked-n16.pth"),
    "superpoint_lightglue.pth": (
        "LightGlue for SuperPoint",
        "https://github.com/cvg/LightGlue/releases/download/v0.1_arxiv/superpoint_lightglue.pth",
    ),
    "disk_lightglue.pth": (
        "LightGlue for DISK",
        "https://github.com/cvg/LightGlue/releases/download/v0.1_arxiv/disk_lightglue.pth",
    ),
    "aliked_lightglue.pth": (
        "LightGlue for ALIKED",
        "https://github.com/cvg/LightGlue/releases/download/v0.1_arxiv/aliked_lightglue.pth",
    ),
    "Pitts30K_struct.mat": (
        "NetVLAD (VGG16, Pittsburgh 30k)",
        "https://cvg-data.inf.ethz.ch/hloc/netvlad/Pitts30K_struct.mat",
    ),
}


def weights_dir(configured: str = "") -> Path:
    """The weights folder: ``configured`` if set, else ``$HPS_WEIGHTS_DIR``, else ``~/.cache/hps/weights``."""
    chosen = configured or os.environ.get("HPS_WEIGHTS_DIR", "")
    return Path(chosen).expanduser() if chosen else Path.home() / ".cache" / "hps" / "weights"


def weights_file(name: str, configured_dir: str = "") -> Path:
    """The path of weights file ``name`` in the weights folder; an input error naming the file
    and its download address when it is not there."""
    path = weights_dir(configured_dir) / name
    if path.is_file() and path.stat().st_size > 0:
        return path
    what, url = WEIGHTS.get(name, ("learned weights", ""))
    where = f"download it from {url}" if url else "put it there"
    raise InputError(
        path,
        f"the {what} weights file is missing: {where} into {path.parent} "
        "(or name another folder with weights_dir, or $HPS_WEIGHTS_DIR)",
    )


def load_torch_weights(path: Path, what: str, key: str | None = None) -> dict:
    """The state dict in torch file ``path`` (under ``key`` if given); an input error naming
    the file when it is not a readable torch checkpoint of that layout."""
    import torch  # torch: heavy  # noqa: PLC0415

    try:
        state = torch.load(Path(path), map_location="cpu", weights_only=True)
        state = state[key] if key is not None else state
    except Exception as exc:  # noqa: BLE001 -- any failure to unpickle a user's file is bad input
        raise InputError(
            path, f"not {what} weights ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
        ) from None
    if not isinstance(state, dict):
        raise InputError(path, f"not {what} weights (no state dict)")
    return state
