"""The surface finishes of a harsh scene (``--realism hard``): the walls, floors and
furniture that make a real localizer fail.

A clean scene gives every surface dense, unique detail (each texture cell picks one of four
variants). Real buildings are not like that. :func:`apply_hard_finishes` gives a layout:

- **blank** walls: plain paint, a faint low-frequency shading and nothing else (one side of
  every room, two in three rooms out of ten, with no posters on them); no feature detector
  finds anything there;
- **repeated** walls: one texture tile shared by every room, repeating every
  ``texture_repeat_m`` with no variants, so the same patch stands on several walls;
- **identical tiles** on every floor and the ceiling (one variant: a period of one tile);
- **repeated furniture**: every chair and every bench looks the same (one variant each);
- **repeated posters**: posters of the other rooms copy one of the first room's, so two
  rooms look alike (a symmetric room);
- the remaining sides keep the unique detail of a clean scene, and so do the stairs.

The finishes are drawn from their own stream (``[seed, 4]``), so the layout itself (rooms,
doorways, seats) is the clean scene's. Each wall side's finish is in ``layout.finishes``
(``gt/scene.json``); :func:`face_finishes` gives the finish of every face of the mesh.
"""

from __future__ import annotations

import numpy as np

from hps_core.synth.scene.layout import SceneLayout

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
        n_blank = 1 if rng.uniform() < 0.7 else 2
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
    layout.posters = posters
    layout.finishes = finishes
    layout.realism = "hard"


def surface_finish(texture: str, layout: SceneLayout) -> str:
    """The finish of a surface textured with ``texture`` (a base name, without its variant)."""
    if layout.realism != "hard":
        return "unique"
    if texture.startswith("paint_"):
        return "blank"
    if texture.startswith("poster_"):
        copies = sum(p["texture"] == texture for p in layout.posters)
        return "repeated" if copies > 1 else "unique"
    if texture in (REPEATED_WALL, "ceiling", "wood_0", "wood_1") or texture.startswith("floor_"):
        return "repeated"
    return "unique"


def face_finishes(face_textures: list[str], layout: SceneLayout) -> np.ndarray:
    """(F,) uint8 index into :data:`FINISHES` of each face, from its texture's base name."""
    lookup = {t: FINISHES.index(surface_finish(t, layout)) for t in set(face_textures)}
    return np.array([lookup[t] for t in face_textures], np.uint8)
