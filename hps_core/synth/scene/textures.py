"""Procedural textures for a scene and the one atlas image that holds them all.

Every surface of the scene is textured from one atlas (one material, so one
``trimesh.Trimesh`` with ``TextureVisuals``): a square tile per name of
``SceneLayout.textures``, drawn from the seed, rich in corners and blobs for ORB/SIFT.
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from hps_core.synth.scene.finishes import surface_finish
from hps_core.synth.scene.layout import SceneLayout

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
    if kind == "paint":  # a plain painted wall: faint, soft shading and no detail at all
        base = _palette(rng, 1, sat=(0.05, 0.25), val=(0.8, 0.95))[0]
        img = base + 3.0 * _fractal(d, T, (256, 128), (1.0, 0.5))[..., None]
    elif kind == "wall":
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


def make_atlas(seed: int, names: list[str], T: int) -> np.ndarray:
    """(rows*T, cols*T, 3) uint8 with the tile of ``names[i]`` at row i // cols, column i % cols."""
    cols = int(np.ceil(np.sqrt(len(names))))
    rows = int(np.ceil(len(names) / cols))
    atlas = np.zeros((rows * T, cols * T, 3), np.uint8)
    first = {}
    for i, name in enumerate(names):
        base, _, variant = name.partition(VARIANT_MARK)
        first.setdefault(base, i)
        kind = base.rsplit("_", 1)[0]
        if base.startswith(("floor_", "tiles_")):
            kind = "floor_wood" if int(base.split("_")[1]) % 2 else "floor_tiles"
        # Each tile its own stream, so adding tiles keeps the others; the variants of one
        # surface share its style stream and differ in their detail streams.
        rng = np.random.default_rng([seed, 2, first[base]])
        detail = np.random.default_rng([seed, 3, i]) if variant else None
        r, c = divmod(i, cols)
        atlas[r * T : (r + 1) * T, c * T : (c + 1) * T] = _texture(kind, rng, T, detail)
    return atlas


def texture_names(layout: SceneLayout) -> list[str]:
    """The atlas tiles of ``layout``, row-major: every variant of each room's wall and floor,
    of the ceiling, the furniture's wood and the concrete, then one tile per poster. A hard
    scene (:mod:`~hps_core.synth.scene.finishes`) has one tile, no variants, for its blank and
    repeated surfaces."""
    if layout.realism == "hard":
        walls = list(dict.fromkeys(room.textures[f"wall{k}"] for room in layout.rooms for k in range(4)))
        walls += [room.textures["wall"] for room in layout.rooms if room.textures["wall"] not in walls]
        unique = [w for w in walls if surface_finish(w, layout) == "unique"]
        return (
            [f"{w}{VARIANT_MARK}{k}" for w in unique for k in range(TEXTURE_VARIANTS)]
            + [w for w in walls if w not in unique]
            + [
                name
                for r in layout.rooms
                for name in (
                    [r.textures["floor"]]
                    if r.textures["floor"].startswith("tiles_")
                    else [f"{r.textures['floor']}{VARIANT_MARK}{k}" for k in range(TEXTURE_VARIANTS)]
                )
            ]
            + ["ceiling", "wood_0", "wood_1"]
            + [f"concrete{VARIANT_MARK}{k}" for k in range(TEXTURE_VARIANTS)]
            + list(dict.fromkeys(p["texture"] for p in layout.posters))
        )
    return (
        [f"wall_{r.id}{VARIANT_MARK}{k}" for r in layout.rooms for k in range(TEXTURE_VARIANTS)]
        + [f"floor_{r.id}{VARIANT_MARK}{k}" for r in layout.rooms for k in range(TEXTURE_VARIANTS)]
        + [
            f"{name}{VARIANT_MARK}{k}"
            for name in ("ceiling", "wood_0", "wood_1", "concrete")
            for k in range(TEXTURE_VARIANTS)
        ]
        + [p["texture"] for p in layout.posters]
    )
