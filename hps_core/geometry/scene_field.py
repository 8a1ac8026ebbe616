"""The scene as the body fit samples it: closest-point grids for the contact terms and an
occupancy field for the interpenetration term, built once per scan and cached.

Everything is in the scene frame (Z up, metres). A grid's node ``(i, j, k)`` sits at
``origin + voxel * (i, j, k)``; arrays are indexed ``[i, j, k]`` (x, y, z).

**Closest points** (``closest``, ``closest_flat``; ``cp_voxel``, default 4 cm, over the scan's
bounds plus ``margin``). Each node holds the point of the scanned surface nearest to it: the
nearest scan sample, slid along that sample's tangent plane to the foot of the node, by at most
about twice the sample spacing. On a plane this is the exact projection, which is affine in the
query, so the trilinear sample between nodes is exact as well; at an edge the slide stops
within the spacing of the last sample. Nodes within ``near_voxels`` (2 voxels) of a sampled
node get the exact nearest sample from a ``cKDTree``. Farther nodes take the nearest sample of
their nearest sampled node (an exact Euclidean distance transform of the sampled nodes), which
is within about a voxel of the exact answer: a k-d tree over a surface-sampled cloud answers far
queries slowly (its cells are tall columns over every surface patch, and a query 1 m above the
floor opens thousands of them). ``closest_flat`` is the same over the *flat* samples only
(normal within 20 degrees of +Z: floors, seats, stair treads), where hips may rest.

**Occupancy** (``occupancy``; ``occ_voxel``, default 2 cm, over the bounds plus 10 cm), 0 in
the air, 1 inside the scene:

1. The *shell* is every node with a scan sample in its cell; the *barrier* is the shell grown
   by one voxel, so that holes of up to two voxels in the scan do not let free space leak.
2. The nodes off the barrier split into 6-connected components (``scipy.ndimage.label``).
3. Each component is decided as a whole where its topology says enough:
   - an enclosed component (not touching the grid border) that holds a free-space seed (a
     camera position) is free;
   - any other enclosed component is decided by a majority vote of the *side test* over its
     nodes: ``(x - p) . n > 0``, x in front of its nearest scan sample p with normal n. A
     closed room is in front of its walls (free), the inside of a closed box is behind its
     faces (occupied). Votes over a whole component outvote a few wrong normals;
   - an open component (touching the grid border) is, when seeds are given but none is in
     it, occupied: the seeds place the person, so it is the outside of a closed scan
     (around, above and under a building whose rooms are closed by a ceiling);
   - any other open component (the air of a room without a ceiling, which also runs around
     the floor's edges to the space under it) is decided node by node by the side test, so
     its air is free and the space under its floor and behind its walls is occupied.
4. Next to the surface, on the free side (the barrier nodes within two voxels of free
   space), occupancy is the ramp ``clip(-(x - p) . n / occ_voxel, 0, 1)``: 0 on and in front
   of the surface, 1 from one voxel behind it, so a foot standing on the floor is barely
   penalized while one sunk into it is; barrier nodes farther from free space are 1.

So the room air is 0; the inside of closed objects, the space under the floor, inside walls
and behind them is 1. Values are kept on a 1/255 grid, so a saved field loads back exactly.
The side test's ``(x - p) . n`` comes from the closest-point grid (trilinear, exact for
planes). The field is sampled trilinearly (gathering the 8 corners) and is differentiable with respect
to the query; beyond one voxel inside the scene its gradient is 0.

**Normals** come from the PLY's ``nx, ny, nz`` when every point has one. Otherwise (or when
some are missing or zero) :func:`estimate_normals` estimates them by PCA over the 16 nearest
neighbours and orients them, in this order of trust:

1. with free-space seeds, towards the side whose free-space component (steps 1-2 above,
   met within 10 cm along the normal) holds a seed while the other side's does not;
2. near edges, where a normal runs along the barrier of the adjacent face, like the
   oriented normals within about 6 cm;
3. the rest (no seeds, or both sides in one component, as around the floor of a room
   without a ceiling) towards the scan's centroid: right for the floor, walls and ceiling
   of one room, not for the faces of furniture. Pass camera positions as seeds.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.cache import cache_dir
from hps_core.errors import InputError, require_file
from hps_core.geometry.scene_io import load_scene

FLAT_MAX_TILT_DEG = 20.0
OCC_MARGIN = 0.1  # m of occupancy grid around the scan: room for the outside to be a border component
NEAR_VOXELS = 2.0  # closest-point nodes this near (in voxels) to a sampled node get exact k-d queries
NORMAL_NEIGHBOURS = 16
MAX_NODES = 500_000_000  # per grid: 2 GB of float32 occupancy; a stray far point makes grids huge
_BUILD_VERSION = 1  # part of the cache key: bump when the build's output changes
_LEVELS = 255  # occupancy quantization, so it saves as uint8 without loss
_FREE, _OCCUPIED, _SIDE = 1, 2, 3  # decisions per component; 0 is the barrier


@dataclass(eq=False)
class SceneField:
    """Precomputed scene grids, sampled by the fit at every step."""

    occ_origin: np.ndarray  # (3,) world position of occupancy node (0, 0, 0)
    occ_voxel: float
    occupancy: np.ndarray  # (nx, ny, nz) float32 in [0, 1]
    cp_origin: np.ndarray  # (3,) world position of closest-point node (0, 0, 0)
    cp_voxel: float
    closest: np.ndarray  # (mx, my, mz, 3) float32 closest scan point per node
    closest_flat: np.ndarray  # (mx, my, mz, 3) float32 closest flat scan point per node
    meta: dict = field(default_factory=dict)
    _torch: dict = field(default_factory=dict, init=False, repr=False)  # (name, dtype, device) -> tensors

    def occupancy_at(self, x):
        """(..., 3) torch points -> (...) occupancy in [0, 1], trilinear, differentiable in x
        (-grad points out of the scene, within a voxel of its surface). Points outside the grid
        take the value at the grid's border. Float32 queries sample the array without a copy;
        another dtype or device makes one copy, kept for later calls."""
        return self._sample("occupancy", x)[..., 0]

    def closest_at(self, x, flat: bool = False):
        """(..., 3) torch points -> (..., 3) closest scan point (closest flat scan point when
        ``flat``), trilinear; it carries a gradient to x, so detach it for a fixed target."""
        return self._sample("closest_flat" if flat else "closest", x)

    def _volume(self, name: str, dtype, device):
        """The grid as a (n0 n1 n2, C) tensor (no copy for float32 on the CPU), with its
        origin, voxel size and shape, made once per dtype and device."""
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        key = (name, dtype, device)
        if key not in self._torch:
            arr = getattr(self, name)
            shape = arr.shape[:3]
            flat = torch.from_numpy(np.ascontiguousarray(arr).reshape(int(np.prod(shape)), -1))
            origin = self.occ_origin if name == "occupancy" else self.cp_origin
            voxel = self.occ_voxel if name == "occupancy" else self.cp_voxel
            self._torch[key] = (
                flat.to(dtype=dtype, device=device),
                torch.as_tensor(origin, dtype=dtype, device=device),
                float(voxel),
                shape,
            )
        return self._torch[key]

    def _sample(self, name: str, x):
        """Trilinear interpolation by gathering the 8 corner nodes of each point: on the CPU
        this is several times faster than ``grid_sample`` on a 3-D volume, forward and
        backward. Points outside the grid take the border value (coordinates clamped)."""
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        flat, origin, voxel, shape = self._volume(name, x.dtype, x.device)
        lead = x.shape[:-1]
        u = (x.reshape(-1, 3) - origin) / voxel
        hi = torch.tensor([n - 1 for n in shape], dtype=x.dtype, device=x.device)
        u = torch.minimum(torch.clamp(u, min=0.0), hi)
        base = torch.minimum(u.detach().floor(), (hi - 1).clamp(min=0)).long()
        f = u - base  # (M, 3) fractions; the gradient flows through these
        stride1, stride0 = shape[2], shape[1] * shape[2]
        i0 = base[:, 0] * stride0 + base[:, 1] * stride1 + base[:, 2]
        d0 = stride0 if shape[0] > 1 else 0
        d1 = stride1 if shape[1] > 1 else 0
        d2 = 1 if shape[2] > 1 else 0
        fx, fy, fz = f[:, 0:1], f[:, 1:2], f[:, 2:3]
        c = lambda off: flat[i0 + off]  # noqa: E731  (M, C) values of one corner
        c00 = c(0) * (1 - fz) + c(d2) * fz
        c01 = c(d1) * (1 - fz) + c(d1 + d2) * fz
        c10 = c(d0) * (1 - fz) + c(d0 + d2) * fz
        c11 = c(d0 + d1) * (1 - fz) + c(d0 + d1 + d2) * fz
        out = (c00 * (1 - fy) + c01 * fy) * (1 - fx) + (c10 * (1 - fy) + c11 * fy) * fx
        return out.reshape(*lead, flat.shape[1])

    def save(self, path) -> None:
        """Write an ``.npz`` (occupancy as uint8 levels, exact for a built field)."""
        levels = np.rint(self.occupancy * np.float32(_LEVELS))
        exact = np.array_equal(levels.astype(np.float32) / np.float32(_LEVELS), self.occupancy)
        occ = {"occupancy_u8": levels.astype(np.uint8)} if exact else {"occupancy": self.occupancy}
        with open(path, "wb") as f:
            np.savez(
                f,
                occ_origin=self.occ_origin,
                occ_voxel=self.occ_voxel,
                cp_origin=self.cp_origin,
                cp_voxel=self.cp_voxel,
                closest=self.closest,
                closest_flat=self.closest_flat,
                meta=json.dumps(self.meta),
                **occ,
            )

    @classmethod
    def load(cls, path) -> SceneField:
        """The field saved at ``path``; ValueError when the file is not one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if "occupancy_u8" in z:
                    occupancy = z["occupancy_u8"].astype(np.float32) / np.float32(_LEVELS)
                else:
                    occupancy = z["occupancy"].astype(np.float32, copy=False)
                out = cls(
                    occ_origin=z["occ_origin"].astype(np.float64),
                    occ_voxel=float(z["occ_voxel"]),
                    occupancy=occupancy,
                    cp_origin=z["cp_origin"].astype(np.float64),
                    cp_voxel=float(z["cp_voxel"]),
                    closest=z["closest"].astype(np.float32, copy=False),
                    closest_flat=z["closest_flat"].astype(np.float32, copy=False),
                    meta=json.loads(str(z["meta"])),
                )
        except (OSError, KeyError, ValueError, EOFError) as exc:
            raise ValueError(f"{path}: not a scene field: {exc}") from None
        if (
            out.occupancy.ndim != 3
            or out.closest.ndim != 4
            or out.closest.shape[-1] != 3
            or out.closest.shape != out.closest_flat.shape
        ):
            raise ValueError(f"{path}: not a scene field: inconsistent shapes")
        return out


# --------------------------------------------------------------------------- reading

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply_vertices(path: Path) -> dict[str, np.ndarray] | None:
    """The vertex properties of a binary PLY whose first element is the vertices, read
    straight from the file; None for any other PLY (the caller falls back to trimesh)."""
    with open(path, "rb") as f:
        head = f.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise InputError(path, "not a PLY file (no 'ply ... end_header' header)")
    eol = head.find(b"\n", end)
    if eol < 0:
        raise InputError(path, "the PLY header is not terminated")
    lines = head[:end].decode("ascii", errors="replace").splitlines()
    fmt, count, props, element = None, None, [], None
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            if element == "vertex":
                break  # the vertex block is complete; what follows does not matter here
            if element is not None:
                return None  # something before the vertices: let trimesh handle it
            element = words[1]
            try:
                count = int(words[2])
            except ValueError:
                raise InputError(path, f"bad PLY element line {line!r}") from None
        elif words[0] == "property" and element == "vertex":
            if len(words) != 3 or words[1] not in _PLY_TYPES:
                return None  # list properties on vertices: unusual, leave to trimesh
            props.append((words[2], _PLY_TYPES[words[1]]))
    if fmt not in ("binary_little_endian", "binary_big_endian") or element != "vertex":
        return None
    dtype = np.dtype([(name, ("<" if fmt == "binary_little_endian" else ">") + t) for name, t in props])
    offset = eol + 1
    if count is None or count <= 0:
        raise InputError(path, "the scan has no points")
    if path.stat().st_size < offset + count * dtype.itemsize:
        raise InputError(path, f"the PLY is truncated: {count:,} vertices do not fit in the file")
    rec = np.memmap(path, dtype, "r", offset=offset, shape=(count,))
    return {name: np.asarray(rec[name]) for name in dtype.names}


def _read_scan(path) -> tuple[np.ndarray, np.ndarray | None]:
    """(P, 3) float32 points and (P, 3) float32 unit normals, or None where the file does not
    give a usable normal for every point. Points with a non-finite coordinate are dropped."""
    path = Path(path)
    require_file(path)
    props = None
    if path.suffix.lower() == ".ply":
        props = read_ply_vertices(path)
    if props is None:
        try:
            cloud = load_scene(path)
        except Exception as exc:  # trimesh raises many types on a damaged file
            raise InputError(path, f"cannot read the scan: {exc}") from None
        vertices = np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))))
        raw = getattr(cloud, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
        props = {k: vertices[:, i] for i, k in enumerate("xyz")} if len(vertices) else {}
        # trimesh keeps the PLY's properties: a structured array (binary) or a dict (ASCII).
        names = raw.dtype.names if isinstance(raw, np.ndarray) else raw.keys() if isinstance(raw, dict) else ()
        for k in ("nx", "ny", "nz"):
            if k in (names or ()) and np.asarray(raw[k]).size == len(vertices):
                props[k] = np.asarray(raw[k]).reshape(-1)
    if not all(k in props for k in "xyz"):
        raise InputError(path, "the scan has no x, y, z vertex coordinates")
    points = np.stack([props[k] for k in "xyz"], axis=1).astype(np.float32)
    normals = None
    if all(k in props for k in ("nx", "ny", "nz")):
        normals = np.stack([props[k] for k in ("nx", "ny", "nz")], axis=1).astype(np.float32)
    keep = np.isfinite(points).all(axis=1)
    if not keep.all():
        points = points[keep]
        normals = None if normals is None else normals[keep]
    if len(points) == 0:
        raise InputError(path, "the scan has no points")
    if normals is not None:
        length = np.linalg.norm(normals, axis=1)
        if not (np.isfinite(length) & (length > 0.5)).all():
            normals = None  # some are missing (zero) or broken: estimate them all, consistently
        else:
            normals /= length[:, None]
    return points, normals


def load_scan_with_normals(path, free_seeds=None, log=print) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) float32 points and (P, 3) float32 unit normals of a scan: the file's normals,
    or estimated (:func:`estimate_normals`, oriented with ``free_seeds`` (S, 3) when given)."""
    points, normals = _read_scan(path)
    if normals is None:
        log(f"{path}: no usable normals in the file; estimating them from {len(points):,} points")
        normals = estimate_normals(points, free_seeds=free_seeds, log=log)
    return points, normals


def flat_mask(normals: np.ndarray, max_tilt_deg: float = FLAT_MAX_TILT_DEG) -> np.ndarray:
    """(P,) bool: the (P, 3) unit normals within ``max_tilt_deg`` of +Z (upward-facing
    floors, seats, stair treads)."""
    return np.asarray(normals)[:, 2] >= np.cos(np.radians(max_tilt_deg))


# --------------------------------------------------------------------------- normals


def estimate_normals(
    points: np.ndarray, k: int = NORMAL_NEIGHBOURS, free_seeds=None, occ_voxel: float = 0.02, log=print
) -> np.ndarray:
    """(P, 3) float32 unit normals of (P, 3) points: the least-variance direction of each
    point's ``k`` nearest neighbours, turned towards the free space (see the module notes)."""
    from scipy.spatial import cKDTree  # Blender's side imports this module: numpy only  # noqa: PLC0415

    points = np.asarray(points, np.float32)
    tree = cKDTree(points)
    normals = np.empty_like(points)
    k = int(min(k, len(points)))
    for s in range(0, len(points), 250_000):  # bounds the (chunk, k, 3) neighbourhoods
        _, nb = tree.query(points[s : s + 250_000], k=k, workers=-1)
        nb = nb.reshape(len(nb), k)
        local = points[nb] - points[nb].mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", local, local)
        normals[s : s + len(nb)] = np.linalg.eigh(cov)[1][:, :, 0]  # eigenvalues ascending
    del tree
    towards = np.zeros(len(points))
    if free_seeds is not None and len(np.atleast_2d(free_seeds)):
        towards = _seeded_side(points, normals, np.atleast_2d(np.asarray(free_seeds, np.float64)), occ_voxel).astype(
            np.float64
        )
    seeded = towards != 0
    normals[towards < 0] *= -1
    # Near an edge the topology cannot tell (the normal runs along the barrier of the other
    # face); agree with the oriented normals within a few centimetres instead.
    towards = np.where(seeded, 1.0, _agreement(points, normals, seeded)) if seeded.any() else towards
    by_neighbours = ~seeded & (towards != 0)
    rest = towards == 0
    centroid = points.mean(axis=0)
    towards[rest] = np.einsum("ij,ij->i", centroid - points[rest], normals[rest])
    normals[towards < 0] *= -1
    log(
        f"normals: estimated (k={k}), oriented towards the seeded free space: {np.count_nonzero(seeded):,}; "
        f"like their neighbours: {np.count_nonzero(by_neighbours):,}; towards the centroid: "
        f"{np.count_nonzero(rest):,}"
    )
    return normals


def _agreement(points: np.ndarray, normals: np.ndarray, oriented: np.ndarray, voxel: float = 0.04) -> np.ndarray:
    """(P,) dot of each normal with the sum of the ``oriented`` normals in the 3 x 3 x 3
    voxels around it (0 where there are none)."""
    from scipy import ndimage  # Blender's side imports this module: numpy only  # noqa: PLC0415

    grid = _Grid.around(points, voxel, voxel)
    cell = np.ravel_multi_index(tuple(grid.nearest_node(points).T), grid.shape)
    out = np.zeros(len(points))
    for a in range(3):
        total = np.bincount(cell[oriented], weights=normals[oriented, a], minlength=int(np.prod(grid.shape)))
        total = ndimage.uniform_filter(total.reshape(grid.shape), size=3, mode="constant")
        out += total.ravel()[cell] * normals[:, a]
    out[np.abs(out) < 1e-9] = 0.0
    return out


def _seeded_side(points, normals, seeds, voxel, reach: int = 5) -> np.ndarray:
    """(P,) int8: +1 where the first free-space component met along +normal (within ``reach``
    voxels) holds a seed and the one met along -normal does not, -1 for the reverse, 0 where
    that cannot tell (a side still on the barrier, or both sides in one component, as around
    the floor of a room without a ceiling)."""
    grid = _Grid.around(points, voxel, OCC_MARGIN)
    labels, count = _free_components(points, grid)
    seeded = np.zeros(count + 1, bool)
    seeded[labels[_seed_nodes(grid, seeds)]] = True
    seeded[0] = False
    out = np.zeros(len(points), np.int8)
    for s in range(0, len(points), 500_000):
        p, n = points[s : s + 500_000].astype(np.float64), normals[s : s + 500_000]
        met = []
        for sign in (1.0, -1.0):
            found = np.zeros(len(p), labels.dtype)
            for h in np.arange(1.5, reach + 0.5):  # step off the barrier, a voxel at a time
                lab = labels[tuple(grid.nearest_node(p + sign * h * voxel * n).T)]
                found = np.where(found == 0, lab, found)
            met.append(found)
        # Both sides must leave the barrier: near an edge a normal can run along the barrier of
        # the adjacent face, and "not seeded" there means "not seen", not "inside".
        seen = (met[0] > 0) & (met[1] > 0)
        ahead, behind = seeded[met[0]], seeded[met[1]]
        out[s : s + len(p)] = np.where(seen & ahead & ~behind, 1, np.where(seen & behind & ~ahead, -1, 0))
    return out


# --------------------------------------------------------------------------- grids


@dataclass(frozen=True)
class _Grid:
    origin: np.ndarray  # (3,) float64 world position of node (0, 0, 0)
    voxel: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, points: np.ndarray, voxel: float, margin: float) -> _Grid:
        lo, hi = points.min(axis=0).astype(np.float64), points.max(axis=0).astype(np.float64)
        shape = np.ceil((hi - lo + 2 * margin) / voxel).astype(int) + 1
        if np.prod(shape, dtype=np.float64) > MAX_NODES:
            raise ValueError(
                f"the scan spans {np.round(hi - lo, 1).tolist()} m: a {voxel} m grid over it would have "
                f"{np.prod(shape, dtype=np.float64):.3g} nodes (stray points far away? "
                f"otherwise use coarser voxels)"
            )
        return cls(lo - margin, float(voxel), tuple(int(n) for n in shape))

    def axis(self, a: int) -> np.ndarray:
        return self.origin[a] + self.voxel * np.arange(self.shape[a])

    def nearest_node(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) int64 index of the node nearest each point, clipped to the grid."""
        ijk = np.rint((np.asarray(points, np.float64) - self.origin) / self.voxel).astype(np.int64)
        return np.clip(ijk, 0, np.array(self.shape) - 1)

    def positions(self, flat: np.ndarray) -> np.ndarray:
        """(K, 3) float64 world positions of nodes given by flat index."""
        return self.origin + self.voxel * np.stack(np.unravel_index(flat, self.shape), axis=1)


def _seed_nodes(grid: _Grid, seeds: np.ndarray) -> tuple[np.ndarray, ...]:
    """Index tuple of the nodes of the seeds that fall inside ``grid``."""
    seeds = np.asarray(seeds, np.float64).reshape(-1, 3)
    u = (seeds - grid.origin) / grid.voxel
    inside = np.isfinite(u).all(axis=1) & (u >= 0).all(axis=1) & (u <= np.array(grid.shape) - 1).all(axis=1)
    return tuple(grid.nearest_node(seeds[inside]).T)


def _sample_spacing(points: np.ndarray, tree) -> float:
    """Median distance between a scan sample and its nearest neighbour."""
    rng = np.random.default_rng(0)
    pick = rng.choice(len(points), size=min(len(points), 20_000), replace=False)
    d, _ = tree.query(points[pick], k=2, workers=-1)
    return float(np.median(d[:, 1])) if len(points) > 1 else 0.0


def _closest_point_grid(
    points: np.ndarray, normals: np.ndarray, grid: _Grid, near_voxels: float = NEAR_VOXELS
) -> tuple[np.ndarray, np.ndarray]:
    """(mx, my, mz, 3) float32 closest scan point of every node, and (mx, my, mz) float32 offset
    ``(x - p) . n`` of the node x from its nearest sample p along that sample's normal n."""
    from scipy import ndimage  # Blender's side imports this module: numpy only  # noqa: PLC0415
    from scipy.spatial import cKDTree  # Blender's side imports this module: numpy only  # noqa: PLC0415

    shape, count = grid.shape, int(np.prod(grid.shape))
    sampled = np.zeros(shape, bool)
    sampled[tuple(grid.nearest_node(points).T)] = True
    feature = ndimage.distance_transform_edt(~sampled, return_distances=False, return_indices=True)
    del sampled
    d2 = np.zeros(shape, np.float32)  # squared voxels to the nearest sampled node
    for a in range(3):
        ramp = np.arange(shape[a], dtype=np.int32).reshape([-1 if b == a else 1 for b in range(3)])
        d2 += np.square(feature[a] - ramp, dtype=np.float32)
    nearest_sampled = feature[0]  # flat index of the nearest sampled node, built in place (int32)
    nearest_sampled *= shape[1]
    nearest_sampled += feature[1]
    nearest_sampled *= shape[2]
    nearest_sampled += feature[2]
    nearest_sampled = nearest_sampled.ravel()
    del feature
    near = np.flatnonzero(d2.ravel() <= near_voxels**2)
    del d2
    tree = cKDTree(points)
    spacing = _sample_spacing(points, tree)
    nearest = np.empty(count, np.int32)
    for s in range(0, len(near), 1_000_000):
        nearest[near[s : s + 1_000_000]] = tree.query(grid.positions(near[s : s + 1_000_000]), workers=-1)[1]
    del tree
    is_near = np.zeros(count, bool)
    is_near[near] = True
    del near
    far = np.flatnonzero(~is_near)
    nearest[far] = nearest[nearest_sampled[far]]  # sampled nodes are near, so already answered
    del far, nearest_sampled
    closest = np.empty((count, 3), np.float32)
    offset = np.empty(count, np.float32)
    slide_near, slide_far = 2.0 * spacing, 2.0 * spacing + grid.voxel
    for s in range(0, count, 1 << 18):
        idx = np.arange(s, min(s + (1 << 18), count))
        p, n = points[nearest[idx]].astype(np.float64), normals[nearest[idx]].astype(np.float64)
        r = grid.positions(idx) - p
        along = np.einsum("ij,ij->i", r, n)
        tangent = r - along[:, None] * n
        length = np.linalg.norm(tangent, axis=1)
        limit = np.where(is_near[idx], slide_near, slide_far)
        closest[idx] = p + tangent * np.minimum(1.0, limit / np.maximum(length, 1e-12))[:, None]
        offset[idx] = along
    return closest.reshape(*shape, 3), offset.reshape(shape)


def _free_components(points: np.ndarray, grid: _Grid) -> tuple[np.ndarray, int]:
    """(nx, ny, nz) labels of the 6-connected components of the nodes off the barrier (the
    shell grown by one voxel); 0 on the barrier. uint16 where the count allows, else int32."""
    from scipy import ndimage  # Blender's side imports this module: numpy only  # noqa: PLC0415

    shell = np.zeros(grid.shape, bool)
    shell[tuple(grid.nearest_node(points).T)] = True
    open_ = ~ndimage.binary_dilation(shell)
    del shell
    labels = np.empty(grid.shape, np.uint16)
    try:
        count = ndimage.label(open_, output=labels)
    except RuntimeError:  # more components than uint16 holds
        labels, count = ndimage.label(open_)
    return labels, int(count)


def _resample_slab(values: np.ndarray, src: _Grid, dst: _Grid, i0: int, i1: int) -> np.ndarray:
    """(i1 - i0, ny, nz) float32 trilinear samples of ``values`` (on ``src``) at the nodes of
    ``dst`` with first index in [i0, i1), interpolating one axis at a time."""
    out = values
    for a in range(3):
        coords = dst.axis(a)[i0:i1] if a == 0 else dst.axis(a)
        u = np.clip((coords - src.origin[a]) / src.voxel, 0, src.shape[a] - 1)
        lo = np.clip(np.floor(u).astype(np.int64), 0, max(src.shape[a] - 2, 0))
        hi = np.minimum(lo + 1, src.shape[a] - 1)
        w = (u - lo).astype(np.float32).reshape([-1 if b == a else 1 for b in range(3)])
        out = np.take(out, lo, axis=a) * (1 - w) + np.take(out, hi, axis=a) * w
    return out


def _occupancy_levels(
    points: np.ndarray, grid: _Grid, offset: np.ndarray, cp_grid: _Grid, free_seeds: np.ndarray | None, log=print
) -> np.ndarray:
    """(nx, ny, nz) uint8 occupancy on ``grid`` in 1/255 steps (the module notes give the
    method); ``offset`` (mx, my, mz) is the side test ``(x - p) . n`` on ``cp_grid``."""
    from scipy import ndimage  # Blender's side imports this module: numpy only  # noqa: PLC0415

    labels, count = _free_components(points, grid)
    n = count + 1
    border = np.zeros(n, bool)
    for a in range(3):
        for end in (0, -1):
            border[np.unique(np.take(labels, end, axis=a))] = True
    seeded = np.zeros(n, bool)
    if free_seeds is not None:
        seeded[labels[_seed_nodes(grid, free_seeds)]] = True
        seeded[0] = False  # seeds on the barrier say nothing
    # Votes: the side test at the closest-point nodes, each counted in the component it lies in.
    sel = [np.rint((cp_grid.axis(a) - grid.origin[a]) / grid.voxel).astype(np.int64) for a in range(3)]
    keep = [np.flatnonzero((s >= 0) & (s < grid.shape[a])) for a, s in enumerate(sel)]
    voter = labels[np.ix_(*(s[k] for s, k in zip(sel, keep)))].ravel()
    front = (offset[np.ix_(*keep)] > 0).ravel()
    votes = np.bincount(voter, minlength=n)
    ahead = np.bincount(voter, weights=front, minlength=n)
    del voter, front
    decision = np.full(n, _SIDE, np.uint8)
    voted = ~border & (votes > 0)
    decision[voted] = np.where(ahead[voted] > 0.5 * votes[voted], _FREE, _OCCUPIED)
    decision[~border & seeded] = _FREE
    if seeded.any():
        # Seeds place the person; an open component none of them is in is the outside of a
        # closed scan (around and under the building), whatever side of a surface it is on.
        decision[border & ~seeded] = _OCCUPIED
    decision[0] = 0
    log(
        f"occupancy: {count:,} free-space components ({np.count_nonzero(border[1:]):,} open, "
        f"{np.count_nonzero(seeded[1:]):,} with a seed): {np.count_nonzero(decision == _FREE):,} free, "
        f"{np.count_nonzero(decision == _OCCUPIED):,} occupied, {np.count_nonzero(decision == _SIDE):,} "
        f"decided node by node"
    )
    decided = decision[labels]  # (nx, ny, nz) uint8
    del labels
    slabs = [(i, min(i + 32, grid.shape[0])) for i in range(0, grid.shape[0], 32)]
    free = np.empty(grid.shape, bool)
    for i0, i1 in slabs:
        d, part = _resample_slab(offset, cp_grid, grid, i0, i1), decided[i0:i1]
        free[i0:i1] = (part == _FREE) | ((part == _SIDE) & (d > 0))
    near_free = ndimage.binary_dilation(free, iterations=2)
    del free
    for i0, i1 in slabs:  # the levels overwrite the decisions, slab by slab, to save memory
        d, part = _resample_slab(offset, cp_grid, grid, i0, i1), decided[i0:i1]
        occ = np.clip(-d / grid.voxel, 0.0, 1.0)
        occ[part == _FREE] = 0.0
        occ[(part == _OCCUPIED) | ((part == 0) & ~near_free[i0:i1])] = 1.0
        decided[i0:i1] = np.rint(occ * _LEVELS).astype(np.uint8)
    return decided


def build_scene_field(
    points: np.ndarray,
    normals: np.ndarray,
    occ_voxel: float = 0.02,
    cp_voxel: float = 0.04,
    margin: float = 0.5,
    free_seeds=None,
    log=print,
    occ_margin: float = OCC_MARGIN,
) -> SceneField:
    """The :class:`SceneField` of a scan: (P, 3) points and (P, 3) unit normals; ``margin``
    around the closest-point grids, ``occ_margin`` around the occupancy grid (metres);
    ``free_seeds`` (S, 3) points known to be in free space (camera positions)."""
    started = time.perf_counter()
    points = np.ascontiguousarray(points, np.float32)
    normals = np.ascontiguousarray(normals, np.float32)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or normals.shape != points.shape:
        raise ValueError(f"points {points.shape} and normals {normals.shape} must be the same (P, 3), P > 0")
    seeds = None if free_seeds is None else np.asarray(free_seeds, np.float64).reshape(-1, 3)
    cp_grid = _Grid.around(points, cp_voxel, margin)
    occ_grid = _Grid.around(points, occ_voxel, occ_margin)
    log(
        f"scene field: {len(points):,} points; closest-point grid {cp_grid.shape} at {cp_voxel} m, "
        f"occupancy grid {occ_grid.shape} at {occ_voxel} m"
    )
    closest, offset = _closest_point_grid(points, normals, cp_grid)
    levels = _occupancy_levels(points, occ_grid, offset, cp_grid, seeds, log)
    del offset
    flat = flat_mask(normals)
    if flat.any():
        closest_flat, _ = _closest_point_grid(points[flat], normals[flat], cp_grid)
    else:
        log("scene field: no flat (upward-facing) scan points; the flat grid is the full one")
        closest_flat = closest
    occupancy = np.divide(levels, np.float32(_LEVELS), dtype=np.float32)
    del levels
    seconds = time.perf_counter() - started
    log(
        f"scene field: built in {seconds:.1f} s; {np.count_nonzero(flat):,} flat points; "
        f"occupied {np.mean(occupancy >= 0.5):.1%} of the occupancy grid"
    )
    meta = {
        "version": _BUILD_VERSION,
        "points": int(len(points)),
        "flat_points": int(np.count_nonzero(flat)),
        "margin": margin,
        "occ_margin": occ_margin,
        "flat_max_tilt_deg": FLAT_MAX_TILT_DEG,
        "seeds": 0 if seeds is None else int(len(seeds)),
        "build_seconds": round(seconds, 2),
    }
    return SceneField(
        occ_origin=occ_grid.origin,
        occ_voxel=occ_grid.voxel,
        occupancy=occupancy,
        cp_origin=cp_grid.origin,
        cp_voxel=cp_grid.voxel,
        closest=closest,
        closest_flat=closest_flat,
        meta=meta,
    )


def scene_field_for(
    scan_path, free_seeds=None, occ_voxel: float = 0.02, cp_voxel: float = 0.04, log=print
) -> SceneField:
    """The scene field of the scan at ``scan_path``: loaded from the cache
    (``cache_dir("scene")``) when one was built from the same file content, parameters and
    seeds, else built and cached."""

    scan_path = Path(scan_path)
    require_file(scan_path)
    with open(scan_path, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    seeds = None if free_seeds is None else np.asarray(free_seeds, np.float64).reshape(-1, 3)
    seed_key = "none" if seeds is None else hashlib.sha256(np.round(seeds, 3).tobytes()).hexdigest()
    key = hashlib.sha256(json.dumps([_BUILD_VERSION, digest, occ_voxel, cp_voxel, seed_key]).encode()).hexdigest()
    path = cache_dir("scene") / f"scene-{key[:24]}.npz"
    if path.exists():
        try:
            out = SceneField.load(path)
            log(f"scene field: loaded from the cache {path}")
            return out
        except ValueError as exc:
            log(f"scene field: rebuilding an unreadable cache ({exc})")
    points, normals = _read_scan(scan_path)
    source = "file"
    try:
        if normals is None:
            log(f"{scan_path}: no usable normals in the file; estimating them")
            normals, source = estimate_normals(points, free_seeds=seeds, occ_voxel=occ_voxel, log=log), "estimated"
        out = build_scene_field(points, normals, occ_voxel=occ_voxel, cp_voxel=cp_voxel, free_seeds=seeds, log=log)
    except ValueError as exc:  # a scan no grid can cover
        raise InputError(scan_path, str(exc)) from None
    out.meta.update({"scan": str(scan_path), "scan_sha256": digest, "normals": source})
    with atomic_path(path) as tmp:
        out.save(tmp)
    log(f"scene field: cached at {path}")
    return out


# --------------------------------------------------------------------------- evaluation


class SceneSurface:
    """The scan for evaluation: exact nearest sample by k-d tree, built once. Fast for
    queries near the surface (body vertices), slow for ones far from it."""

    def __init__(self, points: np.ndarray, normals: np.ndarray):
        from scipy.spatial import cKDTree  # Blender's side imports this module: numpy only  # noqa: PLC0415

        self.points = np.asarray(points, np.float32)
        self.normals = np.asarray(normals, np.float32)
        self.tree = cKDTree(self.points)

    def signed_distance(self, query: np.ndarray, max_distance: float = np.inf) -> np.ndarray:
        """(M,) float64 distance from each (M, 3) query to its nearest scan point, negative
        where the query lies behind that point's normal (inside the scene); +inf for queries
        with no scan point within ``max_distance`` (a bounded search gives up early)."""
        query = np.asarray(query, np.float64).reshape(-1, 3)
        dist, idx = self.tree.query(query, distance_upper_bound=max_distance, workers=-1)
        found = np.isfinite(dist)
        idx = np.where(found, idx, 0)
        side = np.einsum("ij,ij->i", query - self.points[idx], self.normals[idx])
        return np.where(found, np.where(side < 0, -dist, dist), np.inf)


def signed_distance(points: np.ndarray, normals: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(M,) signed distance of (M, 3) queries to the (P, 3) scan (see :class:`SceneSurface`)."""
    return SceneSurface(points, normals).signed_distance(query)
