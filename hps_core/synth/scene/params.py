"""The knobs of a procedural scene: the ``SceneParams`` of each preset and the limits
shared by the layout, the mesh and the scan."""

from __future__ import annotations

from dataclasses import dataclass

MAX_STEP = 0.2  # m; the highest riser a person steps up without climbing
SPACING_RANGE = (0.005, 0.02)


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


def preset_params(preset: str) -> SceneParams:
    """The ``SceneParams`` of ``preset``; ValueError for an unknown name."""
    if preset not in PRESETS:
        raise ValueError(f"unknown scene preset {preset!r} (expected one of {', '.join(PRESETS)})")
    return PRESETS[preset]


def check_spacing(spacing: float) -> None:
    """ValueError unless the scan's point spacing is within ``SPACING_RANGE``."""
    if not SPACING_RANGE[0] <= spacing <= SPACING_RANGE[1]:
        raise ValueError(f"scan spacing {spacing} m is outside [{SPACING_RANGE[0]}, {SPACING_RANGE[1]}]")
