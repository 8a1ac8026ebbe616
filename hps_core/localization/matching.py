"""Descriptor matching: nearest neighbours with Lowe's ratio test and a mutual check.

Exact matching with one matrix product per image pair (torch): for unit descriptors the
squared distance is ``2 - 2 * dot``. The product runs in bfloat16 where the CPU has
native bfloat16 dot products (AVX512-BF16 or AMX), about three times faster than float32
there; the inputs lose precision below 0.4 %, far inside the ratio test's margin. The
learned matcher, ``lightglue`` (kornia's LightGlue with the user's weights,
:mod:`hps_core.localization.learned`), is registered in :data:`MATCHERS` beside it.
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


def _lightglue(ratio=0.8, precision="auto", extractor="superpoint", weights_dir=""):
    from hps_core.localization.learned import LightGlueMatcher  # kornia: heavy  # noqa: PLC0415

    return LightGlueMatcher(extractor, weights_dir=weights_dir)


# name -> factory(ratio, precision, extractor, weights_dir) -> match. A matcher with
# ``takes_features`` is called with two Features (keypoints, descriptors and image size),
# any other with two descriptor arrays; both return (K, 2) [query row, database row] pairs.
MATCHERS: dict[str, Callable[..., Callable]] = {
    "mutual_ratio": lambda ratio=0.8, precision="auto", extractor="", weights_dir="": (
        lambda q, d, dtype=match_dtype(precision): mutual_ratio_matches(q, d, ratio, dtype)
    ),
    "lightglue": _lightglue,
}


def make_matcher(
    name: str, ratio: float = 0.8, precision: str = "auto", extractor: str = "sift", weights_dir: str = ""
) -> Callable:
    """The matcher ``name`` for ``extractor``'s features (LightGlue has weights per extractor)."""
    if name not in MATCHERS:
        raise InputError("matcher", f"unknown matcher {name!r} (known: {', '.join(MATCHERS)})")
    return MATCHERS[name](ratio, precision, extractor, weights_dir)


def takes_features(match: Callable) -> bool:
    """Whether ``match`` wants two Features rather than two descriptor arrays."""
    return bool(getattr(match, "takes_features", False))


class DatabaseIndex:
    """Approximate matching of a frame against its retrieved database images, in one search:
    an inverted file (faiss ``IndexIVFFlat``, inner product) over every database descriptor,
    searched with the frame's descriptors for their ``neighbours`` nearest among the
    retrieved images' rows only.

    Per frame and retrieved image, the nearest row found is the match; the ratio test takes
    the second nearest found in the same image, or, when the search found only one there, the
    farthest neighbour found (the image's own second nearest is at least that far). The mutual
    check is exact: each matched row's nearest frame descriptor, by one matrix product.

    Against the exact matcher (one product per retrieved image) this computes a few per cent
    of the distances: the frame's descriptors against the inverted file's centres, then
    against the rows in its ``probes`` nearest lists."""

    # Fewer rows and the index pays off no more, and its 16 lists (the fewest) train on fewer
    # than faiss's 39 points per list: the localizer then matches exactly.
    MIN_ROWS = 1024

    def __init__(
        self,
        descriptors: list[np.ndarray],
        probes: int = 8,
        neighbours: int = 16,
        dtype: torch.dtype = torch.float32,
        seed: int = 0,
    ):
        import faiss  # faiss: heavy  # noqa: PLC0415

        sizes = [len(d) for d in descriptors]
        rows = np.concatenate([np.asarray(d, np.float32) for d in descriptors]) if descriptors else None
        if rows is None or len(rows) < 64:
            raise ValueError(f"{0 if rows is None else len(rows)} database descriptors: too few for an index")
        self.starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.image_of_row = np.repeat(np.arange(len(sizes)), sizes)
        lists = int(np.clip(np.sqrt(len(rows)), 16, 1024))
        quantizer = faiss.IndexFlatIP(rows.shape[1])
        self.index = faiss.IndexIVFFlat(quantizer, rows.shape[1], lists, faiss.METRIC_INNER_PRODUCT)
        rng = np.random.default_rng(seed)
        sample = rows[rng.choice(len(rows), min(len(rows), 32 * lists), replace=False)]
        self.index.cp.seed = seed
        # 32 training points per list, not faiss's 39: without this, each build under 39 per
        # list printed a warning on stderr (the k-means itself is the same).
        self.index.cp.min_points_per_centroid = 32
        self.index.train(sample)
        self.index.add(rows)
        self.rows, self.dtype = torch.from_numpy(rows).to(dtype), dtype  # for the mutual check
        self.probes, self.neighbours = probes, neighbours

    def match(self, query: np.ndarray, retrieved: np.ndarray, ratio: float = 0.8) -> dict[int, np.ndarray]:
        """{retrieved image: (K, 2) int64 [query row, image row]} of (N, D) unit descriptors."""
        import faiss  # faiss: heavy  # noqa: PLC0415

        query = np.ascontiguousarray(query, np.float32)
        if len(query) == 0:
            return {}
        # The retrieved images' rows as a bitmap: one bit test per scanned row (a hash set of
        # the ids costs a lookup each, and its construction per frame).
        member = np.zeros(len(self.image_of_row), bool)
        for j in retrieved:
            member[self.starts[j] : self.starts[j + 1]] = True
        bitmap = np.packbits(member, bitorder="little")
        selector = faiss.IDSelectorBitmap(len(member), faiss.swig_ptr(bitmap))
        params = faiss.SearchParametersIVF(sel=selector, nprobe=self.probes)
        sims, found = self.index.search(query, self.neighbours, params=params)
        q_idx, rank = np.nonzero(found >= 0)
        if len(q_idx) == 0:
            return {}
        rows = found[q_idx, rank]
        images = self.image_of_row[rows]
        dist = np.sqrt(np.clip(2 - 2 * sims[q_idx, rank], 0, None))
        # The farthest neighbour found per query row bounds the second nearest of any image
        # (where the search found fewer than ``neighbours`` there is no bound: no match).
        farthest = np.zeros(len(query))
        last = np.nonzero(found[:, -1] >= 0)[0]
        farthest[last] = np.sqrt(np.clip(2 - 2 * sims[last, -1], 0, None))
        # First and second occurrence of each (query row, image) in rank order.
        order = np.lexsort((rank, images, q_idx))
        q_idx, images, rows, dist = q_idx[order], images[order], rows[order], dist[order]
        first = np.ones(len(q_idx), bool)
        first[1:] = (q_idx[1:] != q_idx[:-1]) | (images[1:] != images[:-1])
        heads = np.nonzero(first)[0]
        has_second = np.zeros(len(heads), bool)
        nxt = heads + 1
        inside = nxt < len(q_idx)
        has_second[inside] = ~first[nxt[inside]]
        second = np.where(has_second, dist[np.minimum(nxt, len(dist) - 1)], farthest[q_idx[heads]])
        passes = dist[heads] < ratio * second
        q_keep, img_keep, row_keep = q_idx[heads][passes], images[heads][passes], rows[heads][passes]
        if len(row_keep) == 0:
            return {}
        # Mutual check: each chosen row's nearest query row, exactly.
        cols, inverse = np.unique(row_keep, return_inverse=True)
        back = (self.rows[torch.from_numpy(cols)] @ torch.from_numpy(query).to(self.dtype).T).argmax(dim=1).numpy()
        mutual = back[inverse] == q_keep
        out = {}
        for j in retrieved:
            sel = mutual & (img_keep == j)
            if sel.any():
                out[int(j)] = np.stack([q_keep[sel], row_keep[sel] - self.starts[j]], axis=1).astype(np.int64)
        return out
