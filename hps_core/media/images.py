"""Image files: the suffixes the product reads, a folder's images, and reading one as RGB."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hps_core.errors import InputError, require_file

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file; an input error when it cannot be read."""
    require_file(path)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(path, "not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def list_images(folder: Path) -> list[str]:
    """Image names (relative paths, sorted) under ``folder``, subfolders included."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "image folder does not exist")
    names = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not names:
        raise InputError(folder, f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    return names
