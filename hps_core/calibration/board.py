"""The checkerboard's geometry: its inner corners on the board plane."""

from __future__ import annotations

import numpy as np


def board_corners(cols: int, rows: int, square: float) -> np.ndarray:
    """(cols * rows, 3) inner corners on the board plane z = 0, row by row, as OpenCV
    orders them for a (cols, rows) pattern."""
    x, y = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([x.ravel() * square, y.ravel() * square, np.zeros(x.size)], axis=1)
