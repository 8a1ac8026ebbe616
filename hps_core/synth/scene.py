"""Procedural indoor scenes for synthetic captures: rooms joined by doorways, textured
walls, floors and ceilings, chairs and benches, a staircase up to a landing, and the
dense coloured "scan" sampled from it.

Everything is in the scene frame: Z up, metres, the floor of every room at z = 0. The
same seed gives the same scene, byte for byte; another seed gives another layout.

Rooms are the cells of a small grid (rows x cols, each column and row with its own
size); walls of ``wall_thickness`` sit on the cell boundaries; a random spanning tree of
the cell adjacency (plus, for some presets, an extra edge) decides which walls get a
doorway, so every room is reachable. One or more rooms get a raised landing against a
wall with a straight staircase up to it. Seats go where they leave the doorways, the
staircase and each other clear, and are kept only when a person can walk up to them.

All surfaces are textured from one atlas image (one material, so one ``trimesh.Trimesh``
with ``TextureVisuals``). Each surface is cut at every texture repeat in world-anchored
coordinates, so the texture keeps its physical scale (``texture_repeat_m`` per tile) on
any wall length and stays continuous across the cuts.

``gt/scene.json`` (``SceneLayout.to_json``), all lengths in metres, angles in radians::

    {"version": 1, "seed": 7, "preset": "tiny", "frame": "scene, Z up, metres",
     "wall_thickness": 0.12,
     "rooms": [{"id": 0, "box": [[x0, y0], [x1, y1]],        # interior (wall faces)
                "polygon": [[x, y], ...],                     # the same box, CCW
                "floor_z": 0.0, "ceiling_z": 2.8,
                "textures": {"wall": "wall_0", "floor": "floor_0"}}, ...],
     "doorways": [{"id": 0, "rooms": [0, 1],
                   "centre": [x, y, z],                      # on the wall's mid-plane, at floor level
                   "width": 1.0, "height": 2.05,
                   "normal": [1.0, 0.0]}, ...],              # across the wall, from rooms[0] to rooms[1]
     "seats": [{"id": 0, "kind": "chair" | "bench", "room": 0,
                "top_centre": [x, y, z],                     # centre of the seat's top surface
                "height": 0.45,                              # top above the floor
                "size": [width, depth],                      # across and along the facing direction
                "yaw": 1.57,                                 # facing = (cos yaw, sin yaw)
                "facing": [fx, fy],                          # where a seated person looks
                "approach": [x, y]}, ...],                   # a walkable spot in front of it
     "stairs": [{"id": 0, "room": 1,
                 "footprint": [[x0, y0], [x1, y1]],          # the treads
                 "direction": [dx, dy],                      # uphill
                 "width": 1.1, "rise": 0.17, "going": 0.3,
                 "steps": 4,                                 # risers, the last one onto the landing
                 "bottom_z": 0.0, "top_z": 0.68,
                 "landing": {"box": [[x0, y0], [x1, y1]], "z": 0.68}}, ...],
     "posters": [{"room": 0, "centre": [x, y, z],            # on the wall plane (the quad is 4 mm proud)
                  "normal": [nx, ny], "size": [w, h], "texture": "poster_0"}, ...],
     "textures": ["wall_0~0", ..., "poster_1"],               # atlas tiles, row-major ("~k": variant k)
     "grid": {"cell": 0.1, "origin": [x, y],                 # lower-left corner of cell (0, 0)
              "shape": [ny, nx],                              # row iy is y, column ix is x
              "clearance": 0.2, "max_step": 0.2,
              "walkable": ["0011...", ...],                   # ny strings of nx chars, "1" = a person can stand here
              "floor_z": [[z or null, ...], ...]}}           # top surface under the cell centre, null = no floor

A cell is walkable when its centre is at least ``clearance`` (a body radius) from every
wall, piece of furniture and surface more than ``max_step`` above it. Two 4-neighbours
are connected when both are walkable and their floor heights differ by at most
``max_step``; only the connected component that joins the rooms is kept, so every
walkable cell is reachable from every other (stairs included).
"""

from __future__ import annotations

import colorsys
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image
from scipy.ndimage import distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hps_core.capture import atomic_path, write_atomic
from hps_core.geometry.scene_io import export_glb

MAX_STEP = 0.2  # m; the highest riser a person steps up without climbing
SPACING_RANGE = (0.005, 0.02)
_EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SceneParams:
    grids: tuple[tuple[int, int], ...]  # (rows, cols) choices for the room grid
    room_size: tuple[float, float]  # each column width / row depth, centre to centre of walls
    ceiling: tuple[float, float]
    seats_per_room: tuple[int, int]
    stairs: int
    posters_per_room: tuple[int, int] = (1, 2)
    extra_door_prob: float = 0.0  # chance of one more doorway than the spanning tree needs
    wall_thickness: float = 0.12
    door_width: tuple[float, float] = (0.9, 1.2)
    door_height: tuple[float, float] = (2.0, 2.15)
    rise: tuple[float, float] = (0.15, 0.19)
    steps: tuple[int, int] = (3, 4)  # risers, the last one onto the landing
    going: tuple[float, float] = (0.28, 0.32)
    seat_height: tuple[float, float] = (0.38, 0.55)
    texture_px: int = 512  # pixels per atlas tile
    texture_repeat_m: float = 1.5  # one tile per this many metres of wall or floor
    grid_cell: float = 0.1
    clearance: float = 0.2


PRESETS: dict[str, SceneParams] = {
    "tiny": SceneParams(
        grids=((1, 2), (2, 1)), room_size=(4.0, 5.5), ceiling=(2.8, 3.0), seats_per_room=(1, 2), stairs=1
    ),
    "demo": SceneParams(
        grids=((1, 3), (3, 1), (2, 2)),
        room_size=(4.5, 6.5),
        ceiling=(2.8, 3.1),
        seats_per_room=(2, 3),
        stairs=1,
        extra_door_prob=0.5,
    ),
    "bench": SceneParams(
        grids=((2, 2), (2, 3), (3, 2)),
        room_size=(5.0, 8.0),
        ceiling=(2.8, 3.2),
        seats_per_room=(2, 4),
        stairs=2,
        posters_per_room=(2, 3),
        extra_door_prob=1.0,
    ),
}


# --------------------------------------------------------------------------- layout


@dataclass
class WalkableGrid:
    cell: float
    origin: tuple[float, float]
    walkable: np.ndarray  # (ny, nx) bool
    floor_z: np.ndarray  # (ny, nx) float, nan where there is no floor
    clearance: float
    max_step: float = MAX_STEP

    def centres(self) -> np.ndarray:
        """(ny, nx, 2) xy of every cell centre."""
        ny, nx = self.walkable.shape
        x = self.origin[0] + (np.arange(nx) + 0.5) * self.cell
        y = self.origin[1] + (np.arange(ny) + 0.5) * self.cell
        return np.stack(np.meshgrid(x, y, indexing="xy"), axis=-1)

    def index(self, xy) -> tuple[int, int]:
        """(iy, ix) of the cell that holds point ``xy``."""
        return (
            int(np.floor((xy[1] - self.origin[1]) / self.cell)),
            int(np.floor((xy[0] - self.origin[0]) / self.cell)),
        )

    def to_dict(self) -> dict:
        return {
            "cell": self.cell,
            "origin": list(self.origin),
            "shape": list(self.walkable.shape),
            "clearance": self.clearance,
            "max_step": self.max_step,
            "walkable": ["".join("1" if v else "0" for v in row) for row in self.walkable],
            "floor_z": [[None if np.isnan(v) else float(v) for v in row] for row in self.floor_z],
        }

    @classmethod
    def from_dict(cls, d: dict) -> WalkableGrid:
        walkable = np.array([[c == "1" for c in row] for row in d["walkable"]], dtype=bool).reshape(d["shape"])
        floor_z = np.array([[np.nan if v is None else v for v in row] for row in d["floor_z"]], float)
        return cls(d["cell"], tuple(d["origin"]), walkable, floor_z.reshape(d["shape"]), d["clearance"], d["max_step"])


@dataclass
class SceneLayout:
    seed: int
    preset: str
    wall_thickness: float
    rooms: list[dict]
    doorways: list[dict]
    seats: list[dict]
    stairs: list[dict]
    posters: list[dict]
    grid: WalkableGrid | None = None
    textures: list[str] = field(default_factory=list)  # atlas tile names, row-major
    version: int = 1

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "grid"}
        d["frame"] = "scene, Z up, metres"
        d["grid"] = None if self.grid is None else self.grid.to_dict()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> SceneLayout:
        d = json.loads(text)
        d.pop("frame", None)
        grid = d.pop("grid")
        return cls(**d, grid=None if grid is None else WalkableGrid.from_dict(grid))


def _q(x) -> float:
    """Millimetre-rounded, so the JSON round-trips the layout exactly."""
    return round(float(x), 3)


def _box2(x0, y0, x1, y1) -> list:
    return [[_q(min(x0, x1)), _q(min(y0, y1))], [_q(max(x0, x1)), _q(max(y0, y1))]]


def _axis_box(ax: int, a0: float, a1: float, l0: float, l1: float) -> list:
    """A 2-D box from a range along axis ``ax`` (0 = x, 1 = y) and one along the other."""
    return _box2(a0, l0, a1, l1) if ax == 0 else _box2(l0, a0, l1, a1)


def _room_grid(rng, params: SceneParams):
    rows, cols = params.grids[rng.integers(len(params.grids))]
    xs = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*params.room_size, cols), 2))])
    ys = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*params.room_size, rows), 2))])
    return rows, cols, xs, ys


def _doorways(rng, params, rows, cols, xs, ys, rooms) -> list[dict]:
    edges = [((r, c), (r, c + 1)) for r in range(rows) for c in range(cols - 1)]
    edges += [((r, c), (r + 1, c)) for r in range(rows - 1) for c in range(cols)]
    order = rng.permutation(len(edges))
    parent = list(range(rows * cols))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen, spare = [], []
    for e in order:  # random Kruskal: a random spanning tree, so every room is reachable
        a, b = (edges[e][0][0] * cols + edges[e][0][1], edges[e][1][0] * cols + edges[e][1][1])
        if find(a) != find(b):
            parent[find(a)] = find(b)
            chosen.append(e)
        else:
            spare.append(e)
    if spare and rng.random() < params.extra_door_prob:
        chosen.append(spare[0])
    doors = []
    for e in sorted(chosen):
        (r0, c0), (r1, c1) = edges[e]
        a, b = r0 * cols + c0, r1 * cols + c1
        width = _q(rng.uniform(*params.door_width))
        height = _q(rng.uniform(*params.door_height))
        ax = 0 if c1 != c0 else 1  # the axis the door's normal runs along
        box_a = rooms[a]["box"]
        lo, hi = (box_a[0][1], box_a[1][1]) if ax == 0 else (box_a[0][0], box_a[1][0])
        along = _q(rng.uniform(lo + 0.35 + width / 2, hi - 0.35 - width / 2))
        wall = xs[c1] if ax == 0 else ys[r1]
        centre = [wall, along] if ax == 0 else [along, wall]
        doors.append(
            {
                "id": len(doors),
                "rooms": [a, b],
                "centre": [_q(centre[0]), _q(centre[1]), 0.0],
                "width": width,
                "height": height,
                "normal": [1.0, 0.0] if ax == 0 else [0.0, 1.0],
            }
        )
    return doors


class _Raster:
    """A fine square raster over the layout, for placement tests and the walkable grid."""

    def __init__(self, lo, hi, cell: float, sub: int):
        self.res = cell / sub
        self.sub = sub
        self.origin = (np.floor(np.asarray(lo) / cell) * cell).round(6)
        n = np.ceil((np.asarray(hi) - self.origin) / cell).astype(int)
        self.coarse_shape = (int(n[1]), int(n[0]))
        x = self.origin[0] + (np.arange(n[0] * sub) + 0.5) * self.res
        y = self.origin[1] + (np.arange(n[1] * sub) + 0.5) * self.res
        self.X, self.Y = np.meshgrid(x, y, indexing="xy")

    def box(self, b, pad: float = 0.0) -> np.ndarray:
        (x0, y0), (x1, y1) = b
        return (self.X >= x0 - pad) & (self.X <= x1 + pad) & (self.Y >= y0 - pad) & (self.Y <= y1 + pad)

    def rotated(self, centre, half, yaw: float, pad: float = 0.0) -> np.ndarray:
        """Cells within ``pad`` of the rectangle of half extents ``half`` (along facing, across)."""
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = self.X - centre[0], self.Y - centre[1]
        u, v = dx * c + dy * s, -dx * s + dy * c
        du, dv = np.maximum(np.abs(u) - half[0], 0), np.maximum(np.abs(v) - half[1], 0)
        return du * du + dv * dv <= pad * pad

    def coarse(self, a: np.ndarray) -> np.ndarray:
        """Sample a fine array at the coarse cell centres (which are fine cell centres: sub is odd)."""
        k = self.sub // 2
        return a[k :: self.sub, k :: self.sub]


def _seat_footprint(seat: dict) -> tuple[list, list, float]:
    """Centre, half extents (along facing, across) and yaw of a seat's floor footprint."""
    w, d = seat["size"]
    return seat["top_centre"][:2], [d / 2, w / 2], seat["yaw"]


def _heights_and_free(layout: SceneLayout, R: _Raster) -> tuple[np.ndarray, np.ndarray]:
    """Fine rasters: top-surface height (nan outside floors) and free of walls/furniture."""
    t = layout.wall_thickness
    floor = np.zeros(R.X.shape, bool)
    for room in layout.rooms:
        floor |= R.box(room["box"])
    for door in layout.doorways:
        cx, cy, _ = door["centre"]
        hw = door["width"] / 2
        if door["normal"][0]:
            floor |= R.box([[cx - t / 2, cy - hw], [cx + t / 2, cy + hw]], pad=1e-6)
        else:
            floor |= R.box([[cx - hw, cy - t / 2], [cx + hw, cy + t / 2]], pad=1e-6)
    z = np.where(floor, 0.0, np.nan)
    for st in layout.stairs:
        z[R.box(st["landing"]["box"])] = st["landing"]["z"]
        for k, tread in enumerate(_treads(st), start=1):
            z[R.box(tread)] = k * st["rise"]
    free = floor.copy()
    for seat in layout.seats:
        c, half, yaw = _seat_footprint(seat)
        free &= ~R.rotated(c, half, yaw)
    return z, free


def _treads(st: dict) -> list[list]:
    """The 2-D box of each tread, bottom first."""
    (x0, y0), (x1, y1) = st["footprint"]
    d = st["direction"]
    ax = 0 if d[0] else 1
    sg = d[ax]
    a0, a1 = (x0, x1) if ax == 0 else (y0, y1)
    start = a0 if sg > 0 else a1
    lat = (y0, y1) if ax == 0 else (x0, x1)
    n = st["steps"] - 1
    return [_axis_box(ax, start + sg * k * st["going"], start + sg * (k + 1) * st["going"], *lat) for k in range(n)]


def walkable_components(walkable: np.ndarray, floor_z: np.ndarray, max_step: float = MAX_STEP) -> np.ndarray:
    """(ny, nx) int labels of the connected walkable regions (4-neighbours, |dz| <= max_step); -1 elsewhere."""

    ny, nx = walkable.shape
    ids = np.arange(ny * nx).reshape(ny, nx)
    pairs = []
    for sl_a, sl_b in (
        ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
        ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
    ):
        ok = walkable[sl_a] & walkable[sl_b] & (np.abs(floor_z[sl_a] - floor_z[sl_b]) <= max_step + 1e-6)
        pairs.append(np.stack([ids[sl_a][ok], ids[sl_b][ok]], axis=1))
    pairs = np.concatenate(pairs)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(ny * nx, ny * nx))
    _, labels = connected_components(graph, directed=False)
    return np.where(walkable, labels.reshape(ny, nx), -1)


def _walkable_grid(layout: SceneLayout, params: SceneParams, R: _Raster) -> WalkableGrid:

    z, free = _heights_and_free(layout, R)
    r = params.clearance
    # Distance from a cell centre to the nearest blocked centre overstates the distance to
    # the blocking face by half a cell.
    clear = (distance_transform_edt(free) - 0.5) * R.res >= r
    # A surface more than a step above a cell blocks a body standing there as a wall does.
    zz = np.where(np.isnan(z), -np.inf, z)
    for level in np.unique(z[~np.isnan(z)]):
        higher = zz > level + MAX_STEP + 1e-6
        if higher.any():
            near = (distance_transform_edt(~higher) - 0.5) * R.res < r
            clear &= ~(near & (np.abs(zz - level) < 1e-9))
    walkable = R.coarse(clear & free)
    floor_z = np.round(R.coarse(z), 4)
    return WalkableGrid(params.grid_cell, (float(R.origin[0]), float(R.origin[1])), walkable, floor_z, r)


def _place_stair(rng, params, room: dict, reserved: np.ndarray, R: _Raster) -> dict | None:
    (x0, y0), (x1, y1) = room["box"]
    n = int(rng.integers(params.steps[0], params.steps[1] + 1))
    rise = _q(rng.uniform(*params.rise))
    going = _q(rng.uniform(*params.going))
    for _ in range(40):
        ax = int(rng.integers(2))
        sg = float(rng.choice([-1.0, 1.0]))  # uphill, towards the wall the landing stands against
        a_lo, a_hi = (x0, x1) if ax == 0 else (y0, y1)
        l_lo, l_hi = (y0, y1) if ax == 0 else (x0, x1)
        depth = _q(rng.uniform(1.2, 1.8))
        run = (n - 1) * going
        if depth + run + 1.0 + 1.0 > a_hi - a_lo:
            continue
        length = _q(min(rng.uniform(1.8, 3.0), l_hi - l_lo - 0.2))
        width = _q(min(rng.uniform(1.0, 1.3), length))
        l0 = l_lo if rng.random() < 0.4 else _q(rng.uniform(l_lo, l_hi - length))
        s0 = _q(l0 + rng.uniform(0, length - width))
        wall = a_hi if sg > 0 else a_lo
        land_front = wall - sg * depth
        foot_front = land_front - sg * run
        landing = _axis_box(ax, land_front, wall, l0, l0 + length)
        footprint = _axis_box(ax, foot_front, land_front, s0, s0 + width)
        approach = _axis_box(ax, foot_front - sg * 1.0, foot_front, s0, s0 + width)
        mask = R.box(landing, 0.1) | R.box(footprint, 0.1) | R.box(approach, 0.1)
        if (mask & reserved).any():
            continue
        d = [0.0, 0.0]
        d[ax] = sg
        top = _q(n * rise)
        return {
            "room": room["id"],
            "footprint": footprint,
            "direction": d,
            "width": width,
            "rise": rise,
            "going": going,
            "steps": n,
            "bottom_z": 0.0,
            "top_z": top,
            "landing": {"box": landing, "z": top},
            "_reserve": mask,
        }
    return None


def _place_seat(rng, params, room: dict, kind: str, reserved: np.ndarray, R: _Raster) -> dict | None:
    (x0, y0), (x1, y1) = room["box"]
    inside = R.box(room["box"])
    for _ in range(60):
        height = _q(rng.uniform(*params.seat_height))
        if kind == "bench":
            width, depth = _q(rng.uniform(1.2, 1.9)), _q(rng.uniform(0.36, 0.45))
            side = int(rng.integers(4))  # the wall its back is against: W, E, S, N
            yaw = [0.0, np.pi, np.pi / 2, -np.pi / 2][side]
            gap = 0.05
            if side < 2:
                cx = x0 + gap + depth / 2 if side == 0 else x1 - gap - depth / 2
                cy = rng.uniform(y0 + width / 2 + 0.1, y1 - width / 2 - 0.1)
            else:
                cy = y0 + gap + depth / 2 if side == 2 else y1 - gap - depth / 2
                cx = rng.uniform(x0 + width / 2 + 0.1, x1 - width / 2 - 0.1)
        else:
            width, depth = _q(rng.uniform(0.42, 0.5)), _q(rng.uniform(0.42, 0.5))
            yaw = float(rng.uniform(-np.pi, np.pi))
            cx, cy = rng.uniform(x0 + 0.6, x1 - 0.6), rng.uniform(y0 + 0.6, y1 - 0.6)
        yaw = round(float(yaw), 4)
        c = [_q(cx), _q(cy)]
        half = [depth / 2, width / 2]
        foot = R.rotated(c, half, yaw)
        if (foot & ~inside).any():
            continue
        facing = np.array([np.cos(yaw), np.sin(yaw)])
        front = np.asarray(c) + facing * (depth / 2 + 0.45)
        keep = (R.rotated(c, half, yaw, pad=0.3) | R.rotated(front, [0.45, half[1]], yaw, pad=0.1)) & inside
        if (keep & reserved).any():
            continue
        approach = np.asarray(c) + facing * (depth / 2 + 0.35)
        return {
            "kind": kind,
            "room": room["id"],
            "top_centre": [c[0], c[1], height],
            "height": height,
            "size": [width, depth],
            "yaw": yaw,
            "facing": [round(float(f), 6) for f in facing],
            "approach": [_q(approach[0]), _q(approach[1])],
            "_reserve": keep,
        }
    return None


def _place_posters(rng, params, layout: SceneLayout) -> list[dict]:
    """Posters on walls, clear of doorways and of each other, so no two walls look alike."""
    t = layout.wall_thickness
    posters = []
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room["box"]
        sides = _room_sides(room, layout.doorways, t)
        count = int(rng.integers(params.posters_per_room[0], params.posters_per_room[1] + 1))
        taken: dict[int, list] = {}
        for _ in range(count * 20):
            if sum(map(len, taken.values())) >= count:
                break
            k = int(rng.integers(4))
            n, lo_al, hi_al, doors = sides[k]
            w, h = _q(rng.uniform(0.5, 1.0)), _q(rng.uniform(0.6, 1.1))
            if hi_al - lo_al < w + 0.4:
                continue
            a = _q(rng.uniform(lo_al + 0.2 + w / 2, hi_al - 0.2 - w / 2))
            span = (a - w / 2 - 0.1, a + w / 2 + 0.1)
            if any(s0 < span[1] and span[0] < s1 for s0, s1, _ in doors) or any(
                s0 < span[1] and span[0] < s1 for s0, s1 in taken.get(k, [])
            ):
                continue
            taken.setdefault(k, []).append(span)
            # Above any landing (at most 0.8 m) and below the ceiling.
            zc = _q(min(rng.uniform(1.4, 1.7), room["ceiling_z"] - 0.15 - h / 2))
            plane = [x0, x1, y0, y1][k]
            centre = [plane, a, zc] if k < 2 else [a, plane, zc]
            posters.append(
                {
                    "room": room["id"],
                    "centre": centre,
                    "normal": list(map(float, n[:2])),
                    "size": [w, h],
                    "texture": f"poster_{len(posters)}",
                }
            )
    return posters


def _room_sides(room: dict, doorways: list[dict], t: float) -> list:
    """For the W, E, S, N walls: inward normal, along-wall range and door spans (s0, s1, height)."""
    (x0, y0), (x1, y1) = room["box"]
    sides = [
        [np.array([1.0, 0, 0]), y0, y1, []],
        [np.array([-1.0, 0, 0]), y0, y1, []],
        [np.array([0, 1.0, 0]), x0, x1, []],
        [np.array([0, -1.0, 0]), x0, x1, []],
    ]
    for door in doorways:
        if room["id"] not in door["rooms"]:
            continue
        out_sign = 1 if door["rooms"][0] == room["id"] else -1  # the wall the door is in faces this way
        ax = 0 if door["normal"][0] else 1
        k = (0 if out_sign < 0 else 1) if ax == 0 else (2 if out_sign < 0 else 3)
        along = door["centre"][1 - ax]
        sides[k][3].append((along - door["width"] / 2, along + door["width"] / 2, door["height"]))
    return sides


def _layout(seed: int, preset: str, params: SceneParams) -> SceneLayout:
    rng = np.random.default_rng([seed, 1])
    for _attempt in range(50):
        rows, cols, xs, ys = _room_grid(rng, params)
        t = params.wall_thickness
        ceiling = _q(rng.uniform(*params.ceiling))
        rooms = []
        for r in range(rows):
            for c in range(cols):
                box = _box2(xs[c] + t / 2, ys[r] + t / 2, xs[c + 1] - t / 2, ys[r + 1] - t / 2)
                (bx0, by0), (bx1, by1) = box
                rooms.append(
                    {
                        "id": len(rooms),
                        "box": box,
                        "polygon": [[bx0, by0], [bx1, by0], [bx1, by1], [bx0, by1]],
                        "floor_z": 0.0,
                        "ceiling_z": ceiling,
                        "textures": {"wall": f"wall_{len(rooms)}", "floor": f"floor_{len(rooms)}"},
                    }
                )
        doors = _doorways(rng, params, rows, cols, xs, ys, rooms)
        layout = SceneLayout(seed, preset, t, rooms, doors, [], [], [])
        R = _Raster((-t, -t), (xs[-1] + t, ys[-1] + t), params.grid_cell, 5)
        reserved = np.zeros(R.X.shape, bool)
        for door in doors:  # keep the floor on both sides of every doorway clear
            cx, cy, _ = door["centre"]
            hw = door["width"] / 2 + 0.2
            if door["normal"][0]:
                reserved |= R.box([[cx - 1.1, cy - hw], [cx + 1.1, cy + hw]])
            else:
                reserved |= R.box([[cx - hw, cy - 1.1], [cx + hw, cy + 1.1]])
        for room_id in rng.permutation(len(rooms))[: params.stairs]:
            st = _place_stair(rng, params, rooms[room_id], reserved, R)
            if st is not None:
                reserved |= st.pop("_reserve")
                layout.stairs.append({"id": len(layout.stairs), **st})
        if not layout.stairs:
            continue
        for room in rooms:
            count = int(rng.integers(params.seats_per_room[0], params.seats_per_room[1] + 1))
            for k in range(count):
                # The first room opens with a bench and the second with a chair, so every
                # scene has both kinds.
                kind = (
                    ("bench" if room["id"] == 0 else "chair")
                    if k == 0 and room["id"] < 2
                    else str(rng.choice(["chair", "bench"]))
                )
                seat = _place_seat(rng, params, room, kind, reserved, R)
                if seat is not None:
                    reserved |= seat.pop("_reserve")
                    layout.seats.append({"id": len(layout.seats), **seat})
        kinds = {s["kind"] for s in layout.seats}
        if kinds != {"chair", "bench"}:
            continue
        grid = _walkable_grid(layout, params, R)
        labels = walkable_components(grid.walkable, grid.floor_z)
        # The component that must hold every room, seat approach and the stair top.
        probes = [np.mean(room["box"], axis=0) for room in rooms]
        probes = [_nearest_walkable(grid, p) for p in probes]
        if any(p is None for p in probes):
            continue
        main = labels[probes[0]]
        spots = [grid.index(s["approach"]) for s in layout.seats]
        spots += [grid.index(np.mean(st["landing"]["box"], axis=0)) for st in layout.stairs]
        if any(labels[p] != main for p in probes) or any(labels[s] != main for s in spots):
            continue
        grid.walkable = labels == main
        layout.grid = grid
        layout.posters = _place_posters(rng, params, layout)
        return layout
    raise RuntimeError(f"no valid layout for seed {seed} and preset {preset!r} after 50 attempts")


def _nearest_walkable(grid: WalkableGrid, xy) -> tuple[int, int] | None:
    c = grid.centres()
    d = np.where(grid.walkable, np.hypot(c[..., 0] - xy[0], c[..., 1] - xy[1]), np.inf)
    i = np.unravel_index(np.argmin(d), d.shape)
    return (int(i[0]), int(i[1])) if np.isfinite(d[i]) else None


# --------------------------------------------------------------------------- textures

# Walls, floors, the ceiling and the furniture's wood and concrete come in variants,
# "wall_0~0" ... "wall_0~3": the same colours and kind of pattern, different detail; each
# texture cell of a surface picks one. (Posters are unique already.)
VARIANT_MARK = "~"
TEXTURE_VARIANTS = 4


def _noise(rng, size: int, cell: int) -> np.ndarray:
    """(size, size) smooth value noise in [-1, 1] with features about ``cell`` pixels across."""

    n = size // cell + 3
    g = rng.uniform(-1, 1, (n, n)).astype(np.float32)
    big = cv2.resize(g, (n * cell, n * cell), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[cell : cell + size, cell : cell + size], -1, 1)


def _fractal(rng, size: int, cells=(128, 48, 16, 5), gains=(1.0, 0.6, 0.35, 0.2)) -> np.ndarray:
    return sum(g * _noise(rng, size, c) for c, g in zip(cells, gains)) / sum(gains)


def _palette(rng, k: int, sat=(0.3, 0.9), val=(0.3, 0.95)) -> np.ndarray:

    hues = (rng.uniform() + np.arange(k) / k + rng.uniform(-0.05, 0.05, k)) % 1.0
    return np.array([colorsys.hsv_to_rgb(h, rng.uniform(*sat), rng.uniform(*val)) for h in hues]) * 255


def _shapes(rng, img: np.ndarray, count: int, colours: np.ndarray, size=(6, 60)) -> None:
    """Random filled and outlined circles, boxes, polygons and strokes, drawn in place."""

    T = img.shape[0]
    for _ in range(count):
        col = tuple(float(v) for v in colours[rng.integers(len(colours))])
        kind = rng.integers(5)
        c = tuple(int(v) for v in rng.integers(0, T, 2))
        r = int(rng.integers(*size))
        thick = -1 if rng.random() < 0.6 else int(rng.integers(2, 6))
        if kind == 0:
            cv2.circle(img, c, r, col, thick, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, c, (c[0] + r, c[1] + int(rng.integers(*size))), col, thick, cv2.LINE_AA)
        elif kind == 2:
            pts = (np.asarray(c) + rng.integers(-r, r + 1, (int(rng.integers(3, 6)), 2))).astype(np.int32)
            if thick < 0:
                cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
            else:
                cv2.polylines(img, [pts], True, col, thick, cv2.LINE_AA)
        elif kind == 3:
            end = tuple(int(v) for v in np.asarray(c) + rng.integers(-3 * r, 3 * r + 1, 2))
            cv2.line(img, c, end, col, int(rng.integers(2, 7)), cv2.LINE_AA)
        else:
            cv2.ellipse(img, c, (r, max(2, r // 2)), float(rng.uniform(0, 180)), 0, 360, col, thick, cv2.LINE_AA)


def _texture(kind: str, rng, T: int, detail=None) -> np.ndarray:
    """(T, T, 3) uint8: a procedural surface texture, rich in corners and blobs for ORB/SIFT.
    ``rng`` draws the style (colours, layout) and ``detail`` (default: ``rng`` itself) the
    detail (noise, shapes), so variants of one surface share its look but no features."""

    d = rng if detail is None else detail
    if kind == "wall":
        base = _palette(rng, 1, sat=(0.1, 0.35), val=(0.75, 0.95))[0]
        img = base + 28 * _fractal(d, T)[..., None] * rng.uniform(0.6, 1.0, 3)
        img = np.ascontiguousarray(np.clip(img, 0, 255).astype(np.float32))
        _shapes(d, img, int(rng.integers(60, 110)), _palette(rng, 5), size=(6, 45))
    elif kind == "floor_tiles":
        n = int(rng.choice([3, 4]))
        cols = _palette(rng, 3, sat=(0.05, 0.4), val=(0.35, 0.8))
        idx = d.integers(len(cols), size=(n, n))
        tiles = cols[idx] + d.uniform(-15, 15, (n, n, 3))
        img = cv2.resize(tiles.astype(np.float32), (T, T), interpolation=cv2.INTER_NEAREST)
        veins = np.abs(_fractal(d, T, (90, 30, 10), (1.0, 0.5, 0.25)))
        img = img * (0.75 + 0.25 * np.clip(veins / 0.08, 0, 1))[..., None] + 12 * _noise(d, T, 3)[..., None]
        edge = np.zeros((T, T), np.uint8)
        for k in range(n + 1):
            p = min(T - 1, k * T // n)
            edge[max(0, p - 2) : p + 2, :] = 1
            edge[:, max(0, p - 2) : p + 2] = 1
        img[edge.astype(bool)] = rng.uniform(30, 80)
        img = np.ascontiguousarray(img.astype(np.float32))
        _shapes(d, img, 12, _palette(rng, 3, val=(0.2, 0.5)), size=(3, 14))
    elif kind in ("floor_wood", "wood"):
        planks = int(rng.integers(4, 7)) if kind == "floor_wood" else 1
        colour = _palette(rng, 1, sat=(0.45, 0.7), val=(0.35, 0.7))[0]
        colour = np.array([colour.max(), colour.max() * 0.68, colour.max() * 0.42])  # a brown
        y = np.arange(T)[:, None] * np.ones((1, T))
        x = np.ones((T, 1)) * np.arange(T)[None]
        warp = 40 * _fractal(d, T, (160, 60, 20), (1.0, 0.4, 0.2))
        grain = 0.5 + 0.5 * np.sin((y + warp) * rng.uniform(0.25, 0.45) + 3 * _noise(d, T, 64))
        shade = 0.7 + 0.3 * grain
        plank = np.floor(y * planks / T).astype(int)
        tone = d.uniform(0.75, 1.2, planks)[plank]
        img = colour * (shade * tone)[..., None] + 6 * _noise(d, T, 2)[..., None]
        if planks > 1:
            offs = d.integers(0, T, planks)[plank]
            img[((y * planks) % T < 3) | (((x + offs) % T) < 3)] *= 0.35  # the gaps between boards
        img = np.ascontiguousarray(img.astype(np.float32))
        dark = tuple(float(v) for v in colour * 0.4)
        for _ in range(int(d.integers(15, 25))):  # knots, with a ring round each
            c = tuple(int(v) for v in d.integers(0, T, 2))
            ax = (int(d.integers(6, 18)), int(d.integers(3, 8)))
            cv2.ellipse(img, c, ax, 0, 0, 360, dark, -1, cv2.LINE_AA)
            cv2.ellipse(
                img, c, (ax[0] + 5, ax[1] + 4), 0, 0, 360, tuple(float(v) for v in colour * 0.6), 2, cv2.LINE_AA
            )
        # Wear: scratches, dents and screw heads, the detail a camera locks on to on furniture.
        _shapes(d, img, 60, np.stack([colour * 0.3, colour * 1.25, colour * 0.55]), size=(2, 10))
    elif kind == "ceiling":
        img = 225 + 10 * _fractal(rng, T)[..., None] * np.ones(3)
        img = np.ascontiguousarray(img.astype(np.float32))
        n = 2
        for k in range(n + 1):
            p = min(T - 1, k * T // n)
            img[max(0, p - 3) : p + 3, :] = 150
            img[:, max(0, p - 3) : p + 3] = 150
        holes = rng.random((T // 8, T // 8)) < 0.35  # acoustic tile perforations
        yy, xx = np.nonzero(holes)
        for yv, xv in zip(yy * 8 + 4, xx * 8 + 4):
            img[yv - 1 : yv + 2, xv - 1 : xv + 2] = 120
        _shapes(rng, img, 25, _palette(rng, 3, sat=(0.0, 0.3), val=(0.3, 0.7)), size=(6, 30))
    elif kind == "concrete":
        img = 150 + 45 * _fractal(rng, T)[..., None] * np.ones(3) + rng.uniform(-10, 10, 3)
        img = np.ascontiguousarray(img.astype(np.float32))
        _shapes(rng, img, 140, np.array([[70.0] * 3, [110.0] * 3, [200.0] * 3, [90, 80, 70]]), size=(2, 9))
        _shapes(rng, img, 20, _palette(rng, 3), size=(4, 25))
    elif kind == "poster":
        c0, c1 = _palette(rng, 2)
        ramp = np.linspace(0, 1, T)[:, None, None]
        img = np.ascontiguousarray((c0 * (1 - ramp) + c1 * ramp + np.zeros((T, T, 3))).astype(np.float32))
        _shapes(rng, img, 25, _palette(rng, 6), size=(30, 140))
        ink = tuple(float(v) for v in _palette(rng, 1, val=(0.05, 0.25))[0])
        for line in range(int(rng.integers(6, 12))):  # blocks of "words"
            yv = int(T * 0.55 + line * T * 0.04)
            xv = int(T * 0.08)
            while xv < T * 0.9 and yv < T * 0.95:
                wlen = int(rng.integers(8, 45))
                cv2.rectangle(img, (xv, yv), (xv + wlen, yv + int(T * 0.018)), ink, -1)
                xv += wlen + int(rng.integers(5, 12))
        cv2.rectangle(img, (0, 0), (T - 1, T - 1), ink, 8)
    else:
        raise ValueError(kind)
    return np.clip(img, 0, 255).astype(np.uint8)


def _atlas(seed: int, names: list[str], T: int) -> np.ndarray:
    """(rows*T, cols*T, 3) uint8 with the tile of ``names[i]`` at row i // cols, column i % cols."""
    cols = int(np.ceil(np.sqrt(len(names))))
    rows = int(np.ceil(len(names) / cols))
    atlas = np.zeros((rows * T, cols * T, 3), np.uint8)
    first = {}
    for i, name in enumerate(names):
        base, _, variant = name.partition(VARIANT_MARK)
        first.setdefault(base, i)
        kind = base.rsplit("_", 1)[0]
        if base.startswith("floor_"):
            kind = "floor_wood" if int(base.split("_")[1]) % 2 else "floor_tiles"
        # Each tile its own stream, so adding tiles keeps the others; the variants of one
        # surface share its style stream and differ in their detail streams.
        rng = np.random.default_rng([seed, 2, first[base]])
        detail = np.random.default_rng([seed, 3, i]) if variant else None
        r, c = divmod(i, cols)
        atlas[r * T : (r + 1) * T, c * T : (c + 1) * T] = _texture(kind, rng, T, detail)
    return atlas


# --------------------------------------------------------------------------- mesh


class _MeshBuilder:
    """Collects axis-aligned textured rectangles, each cut at every texture repeat."""

    def __init__(self, names: list[str], T: int, atlas_shape):
        self.tile = {n: divmod(i, int(np.ceil(np.sqrt(len(names))))) for i, n in enumerate(names)}
        self.variants: dict[str, list[tuple[int, int]]] = {}
        for n in names:
            self.variants.setdefault(n.partition(VARIANT_MARK)[0], []).append(self.tile[n])
        self.T = T
        self.H, self.W = atlas_shape[:2]
        self.verts, self.uvs, self.faces = [], [], []
        self.count = 0

    def face(self, lo, hi, n, tex: str, repeat: float, transform=None) -> None:
        """A flat rectangle with corners ``lo``/``hi`` (3,) whose normal is the axis vector ``n``."""
        lo, hi, n = np.asarray(lo, float), np.asarray(hi, float), np.asarray(n, float)
        if abs(n[2]) > 0.5:
            a, b = np.array([1.0, 0, 0]), np.array([0, n[2], 0])
        else:
            a, b = np.cross(_EZ, n), _EZ
        s0, s1 = sorted((lo @ a, hi @ a))
        t0, t1 = sorted((lo @ b, hi @ b))
        if s1 - s0 < 1e-6 or t1 - t0 < 1e-6:
            return
        d = lo @ n
        ss, ts = _cuts(s0, s1, repeat), _cuts(t0, t1, repeat)
        S0, T0 = np.meshgrid(ss[:-1], ts[:-1], indexing="xy")
        S1, T1 = np.meshgrid(ss[1:], ts[1:], indexing="xy")
        S0, T0, S1, T1 = S0.ravel(), T0.ravel(), S1.ravel(), T1.ravel()
        # World-anchored texture coordinates: the tile index of each cell comes from its middle.
        ks, kt = np.floor((S0 + S1) / 2 / repeat), np.floor((T0 + T1) / 2 / repeat)
        fs0, fs1 = (S0 - ks * repeat) / repeat, (S1 - ks * repeat) / repeat
        ft0, ft1 = (T0 - kt * repeat) / repeat, (T1 - kt * repeat) / repeat
        cs = np.stack([S0, S1, S1, S0], 1)
        ct = np.stack([T0, T0, T1, T1], 1)
        fs = np.stack([fs0, fs1, fs1, fs0], 1)
        ft = np.stack([ft0, ft0, ft1, ft1], 1)
        v = cs[..., None] * a + ct[..., None] * b + d * n  # (cells, 4, 3)
        if transform is not None:
            rot, shift = transform
            v = v @ rot.T + shift
        # A wall or floor picks one of its variants per cell, from the cell's world position,
        # so the texture does not repeat with the tile's period: a camera, like a real one, sees
        # each patch of wall once, and localization has no wrong copy to lock on to.
        tiles = self.variants[tex]
        pick = (
            (
                _hash_unit(
                    np.rint(ks).astype(np.int64) * 7919 + int(round(d * 1000)),
                    np.rint(kt).astype(np.int64) * 104729 + int(np.argmax(np.abs(n))),
                    17,
                )
                * len(tiles)
            ).astype(int)
            if len(tiles) > 1
            else np.zeros(len(ks), int)
        )
        row = np.array([tiles[k][0] for k in pick])[:, None]
        col = np.array([tiles[k][1] for k in pick])[:, None]
        pad = 1.0  # keep bilinear lookups off the neighbouring tile
        px = col * self.T + pad + fs * (self.T - 2 * pad)
        py = row * self.T + pad + (1 - ft) * (self.T - 2 * pad)
        uv = np.stack([px / self.W, 1 - py / self.H], -1)
        base = self.count + 4 * np.arange(len(cs))[:, None]
        self.faces.append(np.concatenate([base + [0, 1, 2], base + [0, 2, 3]]))
        self.verts.append(v.reshape(-1, 3))
        self.uvs.append(uv.reshape(-1, 2))
        self.count += 4 * len(cs)

    def box(self, lo, hi, tex: str, repeat: float, skip=("-z",), transform=None) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        for ax in range(3):
            for sign in (-1, 1):
                if ("-+"[sign > 0] + "xyz"[ax]) in skip:
                    continue
                n = np.zeros(3)
                n[ax] = sign
                f_lo, f_hi = lo.copy(), hi.copy()
                if sign > 0:
                    f_lo[ax] = hi[ax]
                else:
                    f_hi[ax] = lo[ax]
                self.face(f_lo, f_hi, n, tex, repeat, transform)

    def mesh(self, atlas: np.ndarray):

        material = trimesh.visual.material.PBRMaterial(
            name="hps_synth_atlas", baseColorTexture=Image.fromarray(atlas), metallicFactor=0.0, roughnessFactor=0.9
        )
        visual = trimesh.visual.TextureVisuals(uv=np.concatenate(self.uvs), material=material)
        return trimesh.Trimesh(np.concatenate(self.verts), np.concatenate(self.faces), visual=visual, process=False)


def _cuts(a: float, b: float, step: float) -> np.ndarray:
    k = np.arange(np.floor(a / step) + 1, np.ceil(b / step))
    inner = k * step
    inner = inner[(inner > a + 1e-6) & (inner < b - 1e-6)]
    return np.concatenate([[a], inner, [b]])


def _rect_minus(r, h) -> list:
    """The 2-D box ``r`` minus box ``h``, as up to four boxes."""
    (x0, y0), (x1, y1) = r
    (hx0, hy0), (hx1, hy1) = h
    if hx0 >= x1 or hx1 <= x0 or hy0 >= y1 or hy1 <= y0:
        return [r]
    out = []
    if hy0 > y0:
        out.append([[x0, y0], [x1, hy0]])
    if hy1 < y1:
        out.append([[x0, hy1], [x1, y1]])
    ya, yb = max(y0, hy0), min(y1, hy1)
    if hx0 > x0:
        out.append([[x0, ya], [hx0, yb]])
    if hx1 < x1:
        out.append([[hx1, ya], [x1, yb]])
    return out


def _build_mesh(layout: SceneLayout, params: SceneParams, atlas: np.ndarray):
    B = _MeshBuilder(layout.textures, params.texture_px, atlas.shape)
    rep = params.texture_repeat_m
    t = layout.wall_thickness
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room["box"]
        zc = room["ceiling_z"]
        floor = [room["box"]]
        for st in layout.stairs:
            if st["room"] == room["id"]:
                for hole in (st["landing"]["box"], st["footprint"]):
                    floor = [p for r in floor for p in _rect_minus(r, hole)]
        for (fx0, fy0), (fx1, fy1) in floor:
            B.face([fx0, fy0, 0], [fx1, fy1, 0], [0, 0, 1], room["textures"]["floor"], rep)
        B.face([x0, y0, zc], [x1, y1, zc], [0, 0, -1], "ceiling", rep)
        for k, (n, lo_al, hi_al, doors) in enumerate(_room_sides(room, layout.doorways, t)):
            plane = [x0, x1, y0, y1][k]

            def piece(a0, a1, z0, z1, k=k, n=n, plane=plane):
                lo = [plane, a0, z0] if k < 2 else [a0, plane, z0]
                hi = [plane, a1, z1] if k < 2 else [a1, plane, z1]
                B.face(lo, hi, n, room["textures"]["wall"], rep)

            cursor = lo_al
            for s0, s1, h in sorted(doors):
                piece(cursor, s0, 0.0, zc)
                piece(s0, s1, h, zc)  # the lintel
                cursor = s1
            piece(cursor, hi_al, 0.0, zc)
    for door in layout.doorways:
        cx, cy, _ = door["centre"]
        hw, h = door["width"] / 2, door["height"]
        wall = layout.rooms[door["rooms"][0]]["textures"]["wall"]
        floor = layout.rooms[door["rooms"][0]]["textures"]["floor"]
        if door["normal"][0]:  # a wall across x: the reveals span x
            B.face([cx - t / 2, cy - hw, 0], [cx + t / 2, cy - hw, h], [0, 1, 0], wall, rep)
            B.face([cx - t / 2, cy + hw, 0], [cx + t / 2, cy + hw, h], [0, -1, 0], wall, rep)
            B.face([cx - t / 2, cy - hw, h], [cx + t / 2, cy + hw, h], [0, 0, -1], wall, rep)
            B.face([cx - t / 2, cy - hw, 0], [cx + t / 2, cy + hw, 0], [0, 0, 1], floor, rep)
        else:
            B.face([cx - hw, cy - t / 2, 0], [cx - hw, cy + t / 2, h], [1, 0, 0], wall, rep)
            B.face([cx + hw, cy - t / 2, 0], [cx + hw, cy + t / 2, h], [-1, 0, 0], wall, rep)
            B.face([cx - hw, cy - t / 2, h], [cx + hw, cy + t / 2, h], [0, 0, -1], wall, rep)
            B.face([cx - hw, cy - t / 2, 0], [cx + hw, cy + t / 2, 0], [0, 0, 1], floor, rep)
    for st in layout.stairs:
        _stair_faces(B, st, layout.rooms[st["room"]], rep)
    for seat in layout.seats:
        _seat_faces(B, seat)
    for p in layout.posters:
        w, h = p["size"]
        n = np.array([*p["normal"], 0.0])
        c = np.asarray(p["centre"], float) + 0.004 * n  # just proud of the wall, so it never z-fights
        lateral = np.cross(_EZ, n)
        lo = c - lateral * w / 2 - _EZ * h / 2
        hi = c + lateral * w / 2 + _EZ * h / 2
        B.face(lo, hi, n, p["texture"], max(w, h))
    return B.mesh(atlas)


def _stair_faces(B: _MeshBuilder, st: dict, room: dict, rep: float) -> None:
    d = st["direction"]
    ax = 0 if d[0] else 1
    lat_ax = 1 - ax
    rise, n = st["rise"], st["steps"]
    (rx0, ry0), (rx1, ry1) = room["box"]
    room_lo, room_hi = np.array([rx0, ry0]), np.array([rx1, ry1])
    down = np.zeros(3)
    down[ax] = -d[ax]
    for k, tread in enumerate(_treads(st), start=1):
        (x0, y0), (x1, y1) = tread
        top = k * rise
        B.face([x0, y0, top], [x1, y1, top], [0, 0, 1], "concrete", rep)
        lo, hi = np.array([x0, y0, (k - 1) * rise]), np.array([x1, y1, top])
        if d[ax] > 0:
            hi[ax] = lo[ax]
        else:
            lo[ax] = hi[ax]
        B.face(lo, hi, down, "concrete", rep)  # the riser
        for sign in (-1, 1):  # the sides of the flight, unless a wall hides them
            edge = (x0, y0)[lat_ax] if sign < 0 else (x1, y1)[lat_ax]
            if abs(edge - (room_lo if sign < 0 else room_hi)[lat_ax]) < 1e-6:
                continue
            n_side = np.zeros(3)
            n_side[lat_ax] = sign
            lo, hi = np.array([x0, y0, 0.0]), np.array([x1, y1, top])
            lo[lat_ax] = hi[lat_ax] = edge
            B.face(lo, hi, n_side, "concrete", rep)
    (lx0, ly0), (lx1, ly1) = st["landing"]["box"]
    H = st["landing"]["z"]
    B.face([lx0, ly0, H], [lx1, ly1, H], [0, 0, 1], "concrete", rep)
    lo2, hi2 = np.array([lx0, ly0]), np.array([lx1, ly1])
    (fx0, fy0), (fx1, fy1) = st["footprint"]
    f_lat = ((fx0, fy0)[lat_ax], (fx1, fy1)[lat_ax])
    for a in range(2):
        for sign in (-1, 1):
            edge = (lo2 if sign < 0 else hi2)[a]
            if abs(edge - (room_lo if sign < 0 else room_hi)[a]) < 1e-6:
                continue  # against a wall
            n_side = np.zeros(3)
            n_side[a] = sign
            other = 1 - a
            spans = [(lo2[other], hi2[other], 0.0)]
            if a == ax and sign == -d[ax]:  # the front, where the top riser of the flight meets it
                spans = [(lo2[other], f_lat[0], 0.0), (f_lat[0], f_lat[1], (n - 1) * rise), (f_lat[1], hi2[other], 0.0)]
            for s0, s1, z0 in spans:
                lo, hi = np.zeros(3), np.zeros(3)
                lo[a] = hi[a] = edge
                lo[other], hi[other] = s0, s1
                lo[2], hi[2] = z0, H
                B.face(lo, hi, n_side, "concrete", rep)


def _seat_faces(B: _MeshBuilder, seat: dict) -> None:
    """A chair (seat board, four legs, backrest) or a bench (top board on two end panels),
    built in the seat's frame (+x = facing) and turned by its yaw."""
    w, dpt = seat["size"]
    h = seat["height"]
    yaw = seat["yaw"]
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    tf = (rot, np.array([seat["top_centre"][0], seat["top_centre"][1], 0.0]))
    hx, hy = dpt / 2, w / 2
    if seat["kind"] == "chair":
        tex, board, leg = "wood_0", 0.04, 0.04
        B.box([-hx, -hy, h - board], [hx, hy, h], tex, 1.0, skip=(), transform=tf)
        for lx in (-hx, hx - leg):
            for ly in (-hy, hy - leg):
                B.box([lx, ly, 0.0], [lx + leg, ly + leg, h - board], tex, 1.0, skip=("-z", "+z"), transform=tf)
        B.box([-hx, -hy, h], [-hx + 0.03, hy, h + 0.42], tex, 1.0, skip=("-z",), transform=tf)
    else:
        tex, board, panel = "wood_1", 0.05, 0.05
        B.box([-hx, -hy, h - board], [hx, hy, h], tex, 1.0, skip=(), transform=tf)
        for ly in (-hy + 0.05, hy - 0.05 - panel):
            B.box([-hx + 0.03, ly, 0.0], [hx - 0.03, ly + panel, h - board], tex, 1.0, skip=("-z", "+z"), transform=tf)


# --------------------------------------------------------------------------- API


def _params(preset: str) -> SceneParams:
    if preset not in PRESETS:
        raise ValueError(f"unknown scene preset {preset!r} (expected one of {', '.join(PRESETS)})")
    return PRESETS[preset]


def generate_scene(seed: int, preset: str = "tiny"):
    """One textured ``trimesh.Trimesh`` (a single atlas material) and its ``SceneLayout``."""
    params = _params(preset)
    layout = _layout(int(seed), preset, params)
    layout.textures = (
        [f"wall_{r['id']}{VARIANT_MARK}{k}" for r in layout.rooms for k in range(TEXTURE_VARIANTS)]
        + [f"floor_{r['id']}{VARIANT_MARK}{k}" for r in layout.rooms for k in range(TEXTURE_VARIANTS)]
        + [
            f"{name}{VARIANT_MARK}{k}"
            for name in ("ceiling", "wood_0", "wood_1", "concrete")
            for k in range(TEXTURE_VARIANTS)
        ]
        + [p["texture"] for p in layout.posters]
    )
    atlas = _atlas(int(seed), layout.textures, params.texture_px)
    return _build_mesh(layout, params, atlas), layout


def _hash_unit(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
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
    if not SPACING_RANGE[0] <= spacing <= SPACING_RANGE[1]:
        raise ValueError(f"scan spacing {spacing} m is outside [{SPACING_RANGE[0]}, {SPACING_RANGE[1]}]")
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
        x = i + offset[0] + jit * (2 * _hash_unit(i, j, salt) - 1)
        y = j + offset[1] + jit * (2 * _hash_unit(i, j, salt + 1) - 1)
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


def write_scene(root: Path, seed: int, preset: str = "tiny", spacing: float = 0.01) -> dict:
    """Write ``scene/mesh.glb``, ``scene/scan.ply`` and ``gt/scene.json`` under ``root``
    (each atomically) and return a small summary."""
    _params(preset)
    if not SPACING_RANGE[0] <= spacing <= SPACING_RANGE[1]:
        raise ValueError(f"scan spacing {spacing} m is outside [{SPACING_RANGE[0]}, {SPACING_RANGE[1]}]")
    root = Path(root)
    mesh, layout = generate_scene(seed, preset)
    points, colours, normals = sample_scan(mesh, spacing, seed)
    export_glb(mesh, root / "scene" / "mesh.glb")  # Y up, as glTF requires
    with atomic_path(root / "scene" / "scan.ply") as tmp:
        tmp.write_bytes(ply_bytes(points, colours, normals))
    write_atomic(root / "gt" / "scene.json", layout.to_json())
    return {
        "seed": int(seed),
        "preset": preset,
        "spacing": spacing,
        "rooms": len(layout.rooms),
        "doorways": len(layout.doorways),
        "seats": len(layout.seats),
        "stairs": len(layout.stairs),
        "faces": int(len(mesh.faces)),
        "area_m2": round(float(mesh.area), 3),
        "points": int(len(points)),
        "files": {"mesh": "scene/mesh.glb", "scan": "scene/scan.ply", "layout": "gt/scene.json"},
    }


__all__ = [
    "PRESETS",
    "SceneParams",
    "SceneLayout",
    "WalkableGrid",
    "generate_scene",
    "sample_scan",
    "write_scene",
    "walkable_components",
    "ply_bytes",
]
