"""Descriptor matching: nearest neighbours with Lowe's ratio test and a mutual check.

Exact matching with one matrix product per image pair (torch): for unit descriptors the
squared distance is ``2 - 2 * dot``. The product runs in bfloat16 where the CPU has
native bfloat16 dot products (AVX512-BF16 or AMX), about three times faster than float32
there; the inputs lose precision below 0.4 %, far inside the ratio test's margin. A learned matcher (SuperGlue,
LightGlue) plugs in as any callable ``(query Features, database Features) -> (K, 2)``
registered in :data:`MATCHERS`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import torch  # the matcher runs in torch  # noqa: TID253

from hps_core.errors import InputError


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 natively."""

    @functools.cache
    def check() -> bool:
        try:
            flags = open("/proc/cpuinfo").read()
        except OSError:
            return False
        return "avx512_bf16" in flags or "amx_bf16" in flags

    return check()


def match_dtype(precision: str) -> torch.dtype:
    """The matmul dtype for ``precision``: "auto" (bfloat16 when native), "float32" or "bfloat16"."""
    if precision == "auto":
        return torch.bfloat16 if native_bfloat16() else torch.float32
    if precision not in ("float32", "bfloat16"):
        raise InputError("match_precision", f"expected auto, float32 or bfloat16, got {precision!r}")
    return getattr(torch, precision)


def mutual_ratio_matches(
    query: np.ndarray | torch.Tensor,
    database: np.ndarray | torch.Tensor,
    ratio: float = 0.8,
    dtype: torch.dtype = torch.float32,
) -> np.ndarray:
    """(K, 2) int64 index pairs [query row, database row] of (N, D) and (M, D) unit
    descriptors that are each other's nearest neighbours and pass the ratio test
    (nearest distance below ``ratio`` times the second nearest)."""
    q = torch.as_tensor(query).to(dtype)
    d = torch.as_tensor(database).to(dtype)
    if len(q) == 0 or len(d) == 0:
        return np.zeros((0, 2), np.int64)
    sim = q @ d.T  # (N, M)
    if d.shape[0] >= 2:
        top, idx = sim.topk(2, dim=1)
        top = top.float()
        dist = (2 - 2 * top).clamp_min(0).sqrt()
        passes = dist[:, 0] < ratio * dist[:, 1]
    else:
        top, idx = sim.max(dim=1, keepdim=True)
        passes = torch.ones(len(q), dtype=torch.bool)
    nearest = idx[:, 0]
    # Mutual check: only the database rows that some query row chose need their own nearest
    # query row, and a row-wise argmax of their product is several times faster than a
    # column-wise argmax of ``sim``.
    cols, inverse = torch.unique(nearest[passes], return_inverse=True)
    back = (d[cols] @ q.T).argmax(dim=1)  # (C,) nearest query row of each chosen database row
    keep = torch.nonzero(passes).squeeze(1)
    keep = keep[back[inverse] == keep]
    return torch.stack([keep, nearest[keep]], dim=1).numpy().astype(np.int64)


# name -> factory(ratio) -> match(query descriptors, database descriptors) -> (K, 2) index pairs
MATCHERS: dict[str, Callable[..., Callable]] = {
    "mutual_ratio": lambda ratio=0.8, precision="auto": (
        lambda q, d, dtype=match_dtype(precision): mutual_ratio_matches(q, d, ratio, dtype)
    ),
}


def make_matcher(name: str, ratio: float = 0.8, precision: str = "auto") -> Callable:
    if name not in MATCHERS:
        raise InputError("matcher", f"unknown matcher {name!r} (known: {', '.join(MATCHERS)})")
    return MATCHERS[name](ratio, precision)
