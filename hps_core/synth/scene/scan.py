"""The scanner's point cloud of a scene: a dense, evenly spaced, coloured sample of the
mesh's surfaces (:func:`sample_scan`) and its binary PLY (:func:`ply_bytes`)."""

from __future__ import annotations

import numpy as np

from hps_core.synth.scene.hashing import hash_unit
from hps_core.synth.scene.params import check_spacing


def _texture_image(mesh) -> np.ndarray | None:
    material = getattr(getattr(mesh, "visual", None), "material", None)
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    return None if image is None else np.asarray(image.convert("RGB"))


def sample_scan(mesh, spacing: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan-like samples of the mesh's surfaces: points (N, 3) float32, colours (N, 3) uint8
    read from the texture at each point's UV, and normals (N, 3) float32.

    Each plane carries a square lattice of pitch ``spacing`` in a frame fixed by its normal,
    jittered by up to 0.15 pitch, so N ~ area / spacing^2, neighbouring triangles of one
    plane share one lattice without seams or doubled points, and the nearest-neighbour
    distance stays near ``spacing`` as a scanner's would (an area-weighted random sample
    would put half the points much closer than that).
    """
    check_spacing(spacing)
    tri = np.asarray(mesh.triangles, np.float64)  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(normal, axis=1)
    keep = area2 > 1e-12
    tri, normal, area2 = tri[keep], normal[keep] / area2[keep, None], area2[keep]
    face_ids = np.nonzero(keep)[0]
    ref = np.where(np.abs(normal[:, 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    u = np.cross(ref, normal)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normal, u)
    q = np.stack([np.einsum("fkc,fc->fk", tri, u), np.einsum("fkc,fc->fk", tri, v)], -1) / spacing  # (F, 3, 2)
    rng = np.random.default_rng([seed, 3])
    offset = rng.uniform(0, 1, 2)
    salt = int(rng.integers(1 << 62))
    jit = 0.15
    lo = np.floor(q.min(axis=1) - offset - jit).astype(np.int64)
    hi = np.ceil(q.max(axis=1) - offset + jit).astype(np.int64)
    ni, nj = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    counts = ni * nj

    uv_face = image = None
    visual = getattr(mesh, "visual", None)
    if getattr(visual, "kind", None) == "texture" and visual.uv is not None:
        image = _texture_image(mesh)
        uv_face = np.asarray(visual.uv, np.float64)[np.asarray(mesh.faces)[face_ids]]  # (F, 3, 2)
    pts, cols, nrms = [], [], []
    # Chunks of triangles with a bounded number of candidate lattice points each.
    bounds = np.searchsorted(np.cumsum(counts), np.arange(0, counts.sum(), 4_000_000), side="right")
    bounds = np.unique(np.concatenate([bounds, [len(counts)]]))
    start = 0
    for stop in bounds:
        if stop <= start:
            continue
        sl = slice(start, stop)
        c = counts[sl]
        f = np.repeat(np.arange(start, stop), c)
        local = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        i = lo[f, 0] + local // nj[f]
        j = lo[f, 1] + local % nj[f]
        x = i + offset[0] + jit * (2 * hash_unit(i, j, salt) - 1)
        y = j + offset[1] + jit * (2 * hash_unit(i, j, salt + 1) - 1)
        a, b, cc = q[f, 0], q[f, 1], q[f, 2]
        # Barycentric coordinates in the triangle's plane.
        e1, e2, p = b - a, cc - a, np.stack([x, y], -1) - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        l1 = (p[:, 0] * e2[:, 1] - p[:, 1] * e2[:, 0]) / det
        l2 = (e1[:, 0] * p[:, 1] - e1[:, 1] * p[:, 0]) / det
        inside = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
        f, l1, l2 = f[inside], l1[inside], l2[inside]
        l0 = 1 - l1 - l2
        bary = np.stack([l0, l1, l2], -1)[..., None]
        pts.append(np.sum(tri[f] * bary, axis=1).astype(np.float32))
        nrms.append(normal[f].astype(np.float32))
        if image is not None:
            uvp = np.sum(uv_face[f] * bary, axis=1)
            H, W = image.shape[:2]
            col = np.clip(np.floor(uvp[:, 0] * W), 0, W - 1).astype(np.int64)
            row = np.clip(np.floor((1 - uvp[:, 1]) * H), 0, H - 1).astype(np.int64)  # UV v runs up
            cols.append(image[row, col])
        else:
            cols.append(np.full((len(f), 3), 180, np.uint8))
        start = stop
    return np.concatenate(pts), np.concatenate(cols), np.concatenate(nrms)


def ply_bytes(points: np.ndarray, colours: np.ndarray, normals: np.ndarray) -> bytes:
    """Binary little-endian PLY with x, y, z, nx, ny, nz (float) and red, green, blue (uchar)."""
    dtype = np.dtype(
        [
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("nx", "<f4"),
            ("ny", "<f4"),
            ("nz", "<f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ]
    )
    rec = np.empty(len(points), dtype)
    for k, name in enumerate("xyz"):
        rec[name] = points[:, k]
        rec["n" + name] = normals[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        rec[name] = colours[:, k]
    props = "".join(f"property {'float' if dtype[n].kind == 'f' else 'uchar'} {n}\n" for n in dtype.names)
    header = f"ply\nformat binary_little_endian 1.0\ncomment hps synth scan\nelement vertex {len(points)}\n{props}end_header\n"
    return header.encode("ascii") + rec.tobytes()


def scan_errors(
    points: np.ndarray,
    normals: np.ndarray,
    seed: int,
    registration_rms_m: tuple[float, float, float] = (0.012, 0.012, 0.004),
    wavelength_m: tuple[float, float] = (4.0, 12.0),
    ranging_sigma_m: float = 0.003,
    modes: int = 6,
) -> tuple[np.ndarray, dict]:
    """A real scanner's errors on the (N, 3) ``points`` (``--realism hard``): the stations'
    registration drift, a smooth displacement field (a sum of ``modes`` plane waves per axis
    of ``wavelength_m``, scaled to ``registration_rms_m`` per axis, less in height, where the
    stations are levelled), and ranging noise of ``ranging_sigma_m`` along the ``normals``.
    Returns the points (float32) and what was made (the field's RMS and largest offset)."""
    rng = np.random.default_rng([int(seed), 6])
    p = np.asarray(points, np.float64)
    field = np.zeros_like(p)
    for axis in range(3):
        for _ in range(modes):
            direction = rng.normal(size=3) * [1.0, 1.0, 0.3]
            k = 2 * np.pi / rng.uniform(*wavelength_m) * direction / np.linalg.norm(direction)
            field[:, axis] += rng.normal() * np.sin(p @ k + rng.uniform(0, 2 * np.pi))
        field[:, axis] *= registration_rms_m[axis] / max(float(np.sqrt(np.mean(field[:, axis] ** 2))), 1e-12)
    noise = rng.normal(0.0, ranging_sigma_m, len(p))[:, None] * np.asarray(normals, np.float64)
    moved = np.linalg.norm(field, axis=1)
    report = {
        "registration_rms_m": [round(float(np.sqrt(np.mean(field[:, a] ** 2))), 4) for a in range(3)],
        "registration_max_m": round(float(moved.max()), 4),
        "wavelength_m": list(wavelength_m),
        "ranging_sigma_m": ranging_sigma_m,
    }
    return (p + field + noise).astype(np.float32), report
