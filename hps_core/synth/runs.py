"""The runs of True in a boolean mask, as the synthetic world makes and reports them."""

from __future__ import annotations

import numpy as np


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(start, stop), ...]: the runs of True in the (T,) ``mask``, ``stop`` exclusive, as
    Python ints, in order."""
    edges = np.diff(np.concatenate(([0], np.asarray(mask).astype(np.int8), [0])))
    return [(int(a), int(b)) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True)]
