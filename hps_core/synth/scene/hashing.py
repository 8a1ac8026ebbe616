"""A counter-based hash to a uniform value, so a lattice point or a texture cell gets the
same random value whichever triangle or face asks for it."""

from __future__ import annotations

import numpy as np


def hash_unit(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """A uniform value in [0, 1) from two int64 lattice indices (splitmix64), so every triangle
    that tests a lattice point sees the same jitter."""
    with np.errstate(over="ignore"):
        x = (i.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (
            j.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
        )
        x ^= np.uint64(salt * 0x165667B19E3779F9 % (1 << 64))
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)
