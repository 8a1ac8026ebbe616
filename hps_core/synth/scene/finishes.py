"""The surface finishes of a harsh scene (``--realism hard``): the walls, floors and
furniture that make a real localizer fail.

A clean scene gives every surface dense, unique detail (each texture cell picks one of four
variants). Real buildings are not like that. :func:`apply_hard_finishes` gives a layout:

- **blank** walls: plain paint, a faint low-frequency shading and nothing else (one side of
  every room, two in three rooms out of ten, with no posters on them); no feature detector
  finds anything there;
- **repeated** walls: one texture tile shared by every room, repeating every
  ``texture_repeat_m`` with no variants, so the same patch stands on several walls;
- **identical tiles** (or boards) on the floors of about half the rooms, at least one, and on the
  ceiling (one variant: a period of one tile);
- **repeated furniture**: every chair and every bench looks the same (one variant each);
- **repeated posters**: posters of the other rooms copy one of the first room's; and on the
  repeated wall of every room hangs the same poster at the same place in the wall's texture
  period, so that wall looks the same in every room (a symmetric room): a localizer that
  sees it alone cannot tell the rooms apart;
- the remaining sides keep the unique detail of a clean scene, and so do the stairs.

The finishes are drawn from their own stream (``[seed, 4]``), so the layout itself (rooms,
doorways, seats) is the clean scene's. Each wall side's finish is in ``layout.finishes``
(``gt/scene.json``); :func:`face_finishes` gives the finish of every face of the mesh.
"""

from __future__ import annotations

import numpy as np

from hps_core.synth.scene.layout import SceneLayout, room_sides

FINISHES = ("unique", "repeated", "blank")
REPEATED_WALL = "wall_rep"
SIDE_NAMES = ("west", "east", "south", "north")  # room_sides' order: inward normals +x, -x, +y, -y


def _side_of(normal) -> int:
    """The index in ``room_sides``' order of the wall a poster with inward ``normal`` hangs on."""
    nx, ny = normal[:2]
    if abs(nx) > 0.5:
        return 0 if nx > 0 else 1
    return 2 if ny > 0 else 3


def apply_hard_finishes(layout: SceneLayout, seed: int) -> None:
    """Give ``layout`` (in place) the harsh finishes of the module docstring."""
    rng = np.random.default_rng([int(seed), 4])
    finishes = []
    for room in layout.rooms:
        order = rng.permutation(4)
        n_blank = 1 if rng.uniform() < 0.75 else 2
        side_finish = {}
        for rank, side in enumerate(order):
            side_finish[int(side)] = "blank" if rank < n_blank else ("repeated" if rank == n_blank else "unique")
        for side in range(4):
            finish = side_finish[side]
            room.textures[f"wall{side}"] = {
                "blank": f"paint_{room.id}",
                "repeated": REPEATED_WALL,
                "unique": room.textures["wall"],
            }[finish]
            finishes.append({"room": room.id, "side": SIDE_NAMES[side], "finish": finish})
    posters = []
    first_room = [p for p in layout.posters if p["room"] == layout.rooms[0].id]
    for p in layout.posters:
        room = layout.rooms[p["room"]]
        if room.textures[f"wall{_side_of(p['normal'])}"].startswith("paint_"):
            continue  # a blank wall stays blank
        if p["room"] != layout.rooms[0].id and first_room and rng.random() < 0.7:
            p = dict(p, texture=first_room[int(rng.integers(len(first_room)))]["texture"], repeats=True)
        posters.append(p)
    layout.posters = posters + _twin_posters(layout)
    # Identical tiles on the floors of about half the rooms (at least one); the others keep variants.
    tiled = rng.uniform(size=len(layout.rooms)) < 0.5
    tiled[int(rng.integers(len(layout.rooms)))] = True
    for room, same in zip(layout.rooms, tiled):
        if same:
            room.textures["floor"] = f"tiles_{room.id}"
    layout.finishes = finishes
    layout.realism = "hard"


TWIN_POSTER = "poster_twin"
TWIN_SIZE = (0.8, 0.9)  # width, height in metres
TWIN_PHASE = 0.75  # the poster's centre along the wall, modulo the texture's period


def _twin_posters(layout: SceneLayout, period: float = 1.5, height: float = 1.55) -> list[dict]:
    """The same poster on the repeated wall of every room, centred at the same point of the
    wall texture's ``period`` (the repeated wall's tile is world-anchored), clear of doors."""
    w, h = TWIN_SIZE
    twins = []
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room.box
        sides = room_sides(room, layout.doorways, layout.wall_thickness)
        for k in range(4):
            if room.textures[f"wall{k}"] != REPEATED_WALL:
                continue
            n, lo_al, hi_al, doors = sides[k]
            # The spans of the posters already on this wall count as doors: the twin keeps clear.
            doors = doors + [
                (
                    q["centre"][1 if k < 2 else 0] - q["size"][0] / 2,
                    q["centre"][1 if k < 2 else 0] + q["size"][0] / 2,
                    0,
                )
                for q in layout.posters
                if q["room"] == room.id and _side_of(q["normal"]) == k
            ]
            a = np.floor(lo_al / period) * period + TWIN_PHASE
            while a <= hi_al - 0.2 - w / 2:
                clear = all(a + w / 2 + 0.1 <= s0 or a - w / 2 - 0.1 >= s1 for s0, s1, _ in doors)
                if a >= lo_al + 0.2 + w / 2 and clear:
                    plane = [x0, x1, y0, y1][k]
                    centre = [plane, float(a), height] if k < 2 else [float(a), plane, height]
                    twins.append(
                        {
                            "room": room.id,
                            "centre": centre,
                            "normal": list(map(float, n[:2])),
                            "size": [w, h],
                            "texture": TWIN_POSTER,
                            "repeats": True,
                        }
                    )
                    break
                a += period
    return twins


def surface_finish(texture: str, layout: SceneLayout) -> str:
    """The finish of a surface textured with ``texture`` (a base name, without its variant)."""
    if layout.realism != "hard":
        return "unique"
    if texture.startswith("paint_"):
        return "blank"
    if texture.startswith("poster_"):
        copies = sum(p["texture"] == texture for p in layout.posters)
        return "repeated" if copies > 1 else "unique"
    if texture in (REPEATED_WALL, "ceiling", "wood_0", "wood_1") or texture.startswith("tiles_"):
        return "repeated"
    return "unique"


def face_finishes(face_textures: list[str], layout: SceneLayout) -> np.ndarray:
    """(F,) uint8 index into :data:`FINISHES` of each face, from its texture's base name."""
    lookup = {t: FINISHES.index(surface_finish(t, layout)) for t in set(face_textures)}
    return np.array([lookup[t] for t in face_textures], np.uint8)
