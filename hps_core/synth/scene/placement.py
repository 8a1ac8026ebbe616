"""The random layout of a procedural scene: rooms on a grid, doorways, stairs up to
landings, seats, posters and the walkable grid (:func:`make_layout`).

Rooms are the cells of a small grid (rows x cols, each column and row with its own
size); walls of ``wall_thickness`` sit on the cell boundaries; a random spanning tree of
the cell adjacency (plus, for some presets, an extra edge) decides which walls get a
doorway, so every room is reachable. One or more rooms get a raised landing against a
wall with a straight staircase up to it. Seats go where they leave the doorways, the
staircase and each other clear, and are kept only when a person can walk up to them.

The records it makes, and ``gt/scene.json``, are described in
:mod:`hps_core.synth.scene.layout`.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from hps_core.synth.scene.layout import (
    Landing,
    Room,
    SceneLayout,
    Seat,
    Stair,
    WalkableGrid,
    axis_box,
    box2,
    q,
    room_sides,
    walkable_components,
)
from hps_core.synth.scene.params import MAX_STEP, SceneParams


def _room_grid(rng, params: SceneParams):
    rows, cols = params.grids[rng.integers(len(params.grids))]
    xs = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*params.room_size, cols), 2))])
    ys = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*params.room_size, rows), 2))])
    return rows, cols, xs, ys


def _doorways(rng, params, rows, cols, xs, ys, rooms: list[Room]) -> list[dict]:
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
        width = q(rng.uniform(*params.door_width))
        height = q(rng.uniform(*params.door_height))
        ax = 0 if c1 != c0 else 1  # the axis the door's normal runs along
        box_a = rooms[a].box
        lo, hi = (box_a[0][1], box_a[1][1]) if ax == 0 else (box_a[0][0], box_a[1][0])
        along = q(rng.uniform(lo + 0.35 + width / 2, hi - 0.35 - width / 2))
        wall = xs[c1] if ax == 0 else ys[r1]
        centre = [wall, along] if ax == 0 else [along, wall]
        doors.append(
            {
                "id": len(doors),
                "rooms": [a, b],
                "centre": [q(centre[0]), q(centre[1]), 0.0],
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


def _heights_and_free(layout: SceneLayout, R: _Raster) -> tuple[np.ndarray, np.ndarray]:
    """Fine rasters: top-surface height (nan outside floors) and free of walls/furniture."""
    t = layout.wall_thickness
    floor = np.zeros(R.X.shape, bool)
    for room in layout.rooms:
        floor |= R.box(room.box)
    for door in layout.doorways:
        cx, cy, _ = door["centre"]
        hw = door["width"] / 2
        if door["normal"][0]:
            floor |= R.box([[cx - t / 2, cy - hw], [cx + t / 2, cy + hw]], pad=1e-6)
        else:
            floor |= R.box([[cx - hw, cy - t / 2], [cx + hw, cy + t / 2]], pad=1e-6)
    z = np.where(floor, 0.0, np.nan)
    for st in layout.stairs:
        z[R.box(st.landing.box)] = st.landing.z
        for k, tread in enumerate(st.treads(), start=1):
            z[R.box(tread)] = k * st.rise
    free = floor.copy()
    for seat in layout.seats:
        c, half, yaw = seat.footprint()
        free &= ~R.rotated(c, half, yaw)
    return z, free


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


def _place_stair(
    rng, params, room: Room, stair_id: int, reserved: np.ndarray, R: _Raster
) -> tuple[Stair, np.ndarray] | None:
    """A stair in ``room`` clear of ``reserved``, and the floor it reserves; None after 40 tries."""
    (x0, y0), (x1, y1) = room.box
    n = int(rng.integers(params.steps[0], params.steps[1] + 1))
    rise = q(rng.uniform(*params.rise))
    going = q(rng.uniform(*params.going))
    for _ in range(40):
        ax = int(rng.integers(2))
        sg = float(rng.choice([-1.0, 1.0]))  # uphill, towards the wall the landing stands against
        a_lo, a_hi = (x0, x1) if ax == 0 else (y0, y1)
        l_lo, l_hi = (y0, y1) if ax == 0 else (x0, x1)
        depth = q(rng.uniform(1.2, 1.8))
        run = (n - 1) * going
        if depth + run + 1.0 + 1.0 > a_hi - a_lo:
            continue
        length = q(min(rng.uniform(1.8, 3.0), l_hi - l_lo - 0.2))
        width = q(min(rng.uniform(1.0, 1.3), length))
        l0 = l_lo if rng.random() < 0.4 else q(rng.uniform(l_lo, l_hi - length))
        s0 = q(l0 + rng.uniform(0, length - width))
        wall = a_hi if sg > 0 else a_lo
        land_front = wall - sg * depth
        foot_front = land_front - sg * run
        landing = axis_box(ax, land_front, wall, l0, l0 + length)
        footprint = axis_box(ax, foot_front, land_front, s0, s0 + width)
        approach = axis_box(ax, foot_front - sg * 1.0, foot_front, s0, s0 + width)
        mask = R.box(landing, 0.1) | R.box(footprint, 0.1) | R.box(approach, 0.1)
        if (mask & reserved).any():
            continue
        d = [0.0, 0.0]
        d[ax] = sg
        top = q(n * rise)
        stair = Stair(
            id=stair_id,
            room=room.id,
            footprint=footprint,
            direction=d,
            width=width,
            rise=rise,
            going=going,
            steps=n,
            bottom_z=0.0,
            top_z=top,
            landing=Landing(box=landing, z=top),
        )
        return stair, mask
    return None


def _place_seat(
    rng, params, room: Room, kind: str, seat_id: int, reserved: np.ndarray, R: _Raster
) -> tuple[Seat, np.ndarray] | None:
    """A ``kind`` seat in ``room`` clear of ``reserved``, and the floor it reserves (itself and
    the space in front of it); None after 60 tries."""
    (x0, y0), (x1, y1) = room.box
    inside = R.box(room.box)
    for _ in range(60):
        height = q(rng.uniform(*params.seat_height))
        if kind == "bench":
            width, depth = q(rng.uniform(1.2, 1.9)), q(rng.uniform(0.36, 0.45))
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
            width, depth = q(rng.uniform(0.42, 0.5)), q(rng.uniform(0.42, 0.5))
            yaw = float(rng.uniform(-np.pi, np.pi))
            cx, cy = rng.uniform(x0 + 0.6, x1 - 0.6), rng.uniform(y0 + 0.6, y1 - 0.6)
        yaw = round(float(yaw), 4)
        c = [q(cx), q(cy)]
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
        seat = Seat(
            id=seat_id,
            kind=kind,
            room=room.id,
            top_centre=[c[0], c[1], height],
            height=height,
            size=[width, depth],
            yaw=yaw,
            facing=[round(float(f), 6) for f in facing],
            approach=[q(approach[0]), q(approach[1])],
        )
        return seat, keep
    return None


def _place_posters(rng, params, layout: SceneLayout) -> list[dict]:
    """Posters on walls, clear of doorways and of each other, so no two walls look alike."""
    t = layout.wall_thickness
    posters = []
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room.box
        sides = room_sides(room, layout.doorways, t)
        count = int(rng.integers(params.posters_per_room[0], params.posters_per_room[1] + 1))
        taken: dict[int, list] = {}
        for _ in range(count * 20):
            if sum(map(len, taken.values())) >= count:
                break
            k = int(rng.integers(4))
            n, lo_al, hi_al, doors = sides[k]
            w, h = q(rng.uniform(0.5, 1.0)), q(rng.uniform(0.6, 1.1))
            if hi_al - lo_al < w + 0.4:
                continue
            a = q(rng.uniform(lo_al + 0.2 + w / 2, hi_al - 0.2 - w / 2))
            span = (a - w / 2 - 0.1, a + w / 2 + 0.1)
            if any(s0 < span[1] and span[0] < s1 for s0, s1, _ in doors) or any(
                s0 < span[1] and span[0] < s1 for s0, s1 in taken.get(k, [])
            ):
                continue
            taken.setdefault(k, []).append(span)
            # Above any landing (at most 0.8 m) and below the ceiling.
            zc = q(min(rng.uniform(1.4, 1.7), room.ceiling_z - 0.15 - h / 2))
            plane = [x0, x1, y0, y1][k]
            centre = [plane, a, zc] if k < 2 else [a, plane, zc]
            posters.append(
                {
                    "room": room.id,
                    "centre": centre,
                    "normal": list(map(float, n[:2])),
                    "size": [w, h],
                    "texture": f"poster_{len(posters)}",
                }
            )
    return posters


def make_layout(seed: int, preset: str, params: SceneParams) -> SceneLayout:
    """The layout of the scene of ``seed``, drawn with ``params`` (those of ``preset``, which
    it records); RuntimeError when 50 draws give no valid layout."""
    rng = np.random.default_rng([seed, 1])
    for _attempt in range(50):
        rows, cols, xs, ys = _room_grid(rng, params)
        t = params.wall_thickness
        ceiling = q(rng.uniform(*params.ceiling))
        rooms = []
        for r in range(rows):
            for c in range(cols):
                box = box2(xs[c] + t / 2, ys[r] + t / 2, xs[c + 1] - t / 2, ys[r + 1] - t / 2)
                (bx0, by0), (bx1, by1) = box
                rooms.append(
                    Room(
                        id=len(rooms),
                        box=box,
                        polygon=[[bx0, by0], [bx1, by0], [bx1, by1], [bx0, by1]],
                        floor_z=0.0,
                        ceiling_z=ceiling,
                        textures={"wall": f"wall_{len(rooms)}", "floor": f"floor_{len(rooms)}"},
                    )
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
            placed = _place_stair(rng, params, rooms[room_id], len(layout.stairs), reserved, R)
            if placed is not None:
                stair, mask = placed
                reserved |= mask
                layout.stairs.append(stair)
        if not layout.stairs:
            continue
        for room in rooms:
            count = int(rng.integers(params.seats_per_room[0], params.seats_per_room[1] + 1))
            for k in range(count):
                # The first room opens with a bench and the second with a chair, so every
                # scene has both kinds.
                kind = (
                    ("bench" if room.id == 0 else "chair")
                    if k == 0 and room.id < 2
                    else str(rng.choice(["chair", "bench"]))
                )
                placed = _place_seat(rng, params, room, kind, len(layout.seats), reserved, R)
                if placed is not None:
                    seat, mask = placed
                    reserved |= mask
                    layout.seats.append(seat)
        kinds = {s.kind for s in layout.seats}
        if kinds != {"chair", "bench"}:
            continue
        grid = _walkable_grid(layout, params, R)
        labels = walkable_components(grid.walkable, grid.floor_z)
        # The component that must hold every room, seat approach and the stair top.
        probes = [np.mean(room.box, axis=0) for room in rooms]
        probes = [_nearest_walkable(grid, p) for p in probes]
        if any(p is None for p in probes):
            continue
        main = labels[probes[0]]
        spots = [grid.index(s.approach) for s in layout.seats]
        spots += [grid.index(np.mean(st.landing.box, axis=0)) for st in layout.stairs]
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
