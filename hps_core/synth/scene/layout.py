"""The layout of a procedural scene: rooms, doorways, seats, stairs, posters and the
walkable grid, as the records that :mod:`hps_core.synth.scene.placement` draws and
``gt/scene.json`` stores.

Everything is in the scene frame: Z up, metres, the floor of every room at z = 0.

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

Rooms, seats and stairs are the dataclasses :class:`Room`, :class:`Seat` and
:class:`Stair` (with its :class:`Landing`); doorways and posters are plain dicts. The
records also answer ``record["key"]`` with the field of that name, as the JSON's dicts do.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hps_core.synth.scene.params import MAX_STEP


def q(x) -> float:
    """Millimetre-rounded, so the JSON round-trips the layout exactly."""
    return round(float(x), 3)


def box2(x0, y0, x1, y1) -> list:
    """The 2-D box [[xmin, ymin], [xmax, ymax]] spanned by two corners, millimetre-rounded."""
    return [[q(min(x0, x1)), q(min(y0, y1))], [q(max(x0, x1)), q(max(y0, y1))]]


def axis_box(ax: int, a0: float, a1: float, l0: float, l1: float) -> list:
    """A 2-D box from a range along axis ``ax`` (0 = x, 1 = y) and one along the other."""
    return box2(a0, l0, a1, l1) if ax == 0 else box2(l0, a0, l1, a1)


@dataclass(frozen=True)
class Room:
    id: int
    box: list  # [[x0, y0], [x1, y1]]: the interior, between the wall faces
    polygon: list  # the same box, CCW
    floor_z: float
    ceiling_z: float
    textures: dict[str, str]  # {"wall": "wall_0", "floor": "floor_0"}


@dataclass(frozen=True)
class Landing:
    box: list  # [[x0, y0], [x1, y1]]
    z: float


@dataclass(frozen=True)
class Stair:
    id: int
    room: int
    footprint: list  # [[x0, y0], [x1, y1]]: the treads
    direction: list  # [dx, dy], uphill
    width: float
    rise: float
    going: float
    steps: int  # risers, the last one onto the landing
    bottom_z: float
    top_z: float
    landing: Landing

    @classmethod
    def from_dict(cls, d: dict) -> Stair:
        return cls(**{**d, "landing": Landing(**d["landing"])})

    def treads(self) -> list[list]:
        """The 2-D box of each tread, bottom first."""
        (x0, y0), (x1, y1) = self.footprint
        d = self.direction
        ax = 0 if d[0] else 1
        sg = d[ax]
        a0, a1 = (x0, x1) if ax == 0 else (y0, y1)
        start = a0 if sg > 0 else a1
        lat = (y0, y1) if ax == 0 else (x0, x1)
        n = self.steps - 1
        return [axis_box(ax, start + sg * k * self.going, start + sg * (k + 1) * self.going, *lat) for k in range(n)]


@dataclass(frozen=True)
class Seat:
    id: int
    kind: str  # "chair" or "bench"
    room: int
    top_centre: list  # [x, y, z]: the centre of the seat's top surface
    height: float  # top above the floor
    size: list  # [width, depth]: across and along the facing direction
    yaw: float  # facing = (cos yaw, sin yaw)
    facing: list  # [fx, fy]: where a seated person looks
    approach: list  # [x, y]: a walkable spot in front of it

    def footprint(self) -> tuple[list, list, float]:
        """Centre, half extents (along facing, across) and yaw of the seat's floor footprint."""
        w, d = self.size
        return self.top_centre[:2], [d / 2, w / 2], self.yaw


def room_sides(room: Room, doorways: list[dict], t: float) -> list:
    """For the W, E, S, N walls: inward normal, along-wall range and door spans (s0, s1, height)."""
    (x0, y0), (x1, y1) = room.box
    sides = [
        [np.array([1.0, 0, 0]), y0, y1, []],
        [np.array([-1.0, 0, 0]), y0, y1, []],
        [np.array([0, 1.0, 0]), x0, x1, []],
        [np.array([0, -1.0, 0]), x0, x1, []],
    ]
    for door in doorways:
        if room.id not in door["rooms"]:
            continue
        out_sign = 1 if door["rooms"][0] == room.id else -1  # the wall the door is in faces this way
        ax = 0 if door["normal"][0] else 1
        k = (0 if out_sign < 0 else 1) if ax == 0 else (2 if out_sign < 0 else 3)
        along = door["centre"][1 - ax]
        sides[k][3].append((along - door["width"] / 2, along + door["width"] / 2, door["height"]))
    return sides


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
    rooms: list[Room]
    doorways: list[dict]
    seats: list[Seat]
    stairs: list[Stair]
    posters: list[dict]
    grid: WalkableGrid | None = None
    textures: list[str] = field(default_factory=list)  # atlas tile names, row-major
    version: int = 1
    realism: str = "clean"  # "hard": the finishes of hps_core.synth.scene.finishes
    finishes: list[dict] = field(default_factory=list)  # {"room", "side", "finish"} of every wall side (hard)

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "grid"}
        if self.realism == "clean":  # a clean scene's file stays what it was
            del d["realism"], d["finishes"]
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
        d["rooms"] = [Room(**r) for r in d["rooms"]]
        d["seats"] = [Seat(**s) for s in d["seats"]]
        d["stairs"] = [Stair.from_dict(s) for s in d["stairs"]]
        return cls(**d, grid=None if grid is None else WalkableGrid.from_dict(grid))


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
