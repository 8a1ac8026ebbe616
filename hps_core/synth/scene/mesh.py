"""The scene's triangle mesh: walls with their doorways cut out, floors, ceilings, door
reveals, stairs and landings, seats and posters, textured from the atlas.

Each surface is cut at every texture repeat in world-anchored coordinates, so the texture
keeps its physical scale (``texture_repeat_m`` per tile) on any wall length and stays
continuous across the cuts.
"""

from __future__ import annotations

import numpy as np
import trimesh
from PIL import Image

from hps_core.synth.scene.hashing import hash_unit
from hps_core.synth.scene.layout import Room, SceneLayout, Seat, Stair, room_sides
from hps_core.synth.scene.params import SceneParams
from hps_core.synth.scene.textures import VARIANT_MARK

_EZ = np.array([0.0, 0.0, 1.0])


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
        self.face_textures: list[str] = []  # the texture's base name of every face, in order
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
                hash_unit(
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
        self.face_textures += [tex] * (2 * len(cs))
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


def build_mesh(layout: SceneLayout, params: SceneParams, atlas: np.ndarray, face_textures: list | None = None):
    """One ``trimesh.Trimesh`` of the whole scene, textured from ``atlas`` (whose tiles are
    ``layout.textures``). ``face_textures``, when given, receives the texture base name of
    every face, in the mesh's order."""
    B = _MeshBuilder(layout.textures, params.texture_px, atlas.shape)
    rep = params.texture_repeat_m
    t = layout.wall_thickness
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room.box
        zc = room.ceiling_z
        floor = [room.box]
        for st in layout.stairs:
            if st.room == room.id:
                for hole in (st.landing.box, st.footprint):
                    floor = [p for r in floor for p in _rect_minus(r, hole)]
        for (fx0, fy0), (fx1, fy1) in floor:
            B.face([fx0, fy0, 0], [fx1, fy1, 0], [0, 0, 1], room.textures["floor"], rep)
        B.face([x0, y0, zc], [x1, y1, zc], [0, 0, -1], "ceiling", rep)
        for k, (n, lo_al, hi_al, doors) in enumerate(room_sides(room, layout.doorways, t)):
            plane = [x0, x1, y0, y1][k]
            pieces = []  # (a0, a1, z0, z1): along the wall and up
            cursor = lo_al
            for s0, s1, h in sorted(doors):
                pieces += [(cursor, s0, 0.0, zc), (s0, s1, h, zc)]  # the wall up to the door, the lintel
                cursor = s1
            pieces.append((cursor, hi_al, 0.0, zc))
            for a0, a1, z0, z1 in pieces:
                lo = [plane, a0, z0] if k < 2 else [a0, plane, z0]
                hi = [plane, a1, z1] if k < 2 else [a1, plane, z1]
                B.face(lo, hi, n, room.textures.get(f"wall{k}", room.textures["wall"]), rep)
    for door in layout.doorways:
        cx, cy, _ = door["centre"]
        hw, h = door["width"] / 2, door["height"]
        wall = layout.rooms[door["rooms"][0]].textures["wall"]
        floor = layout.rooms[door["rooms"][0]].textures["floor"]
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
        _stair_faces(B, st, layout.rooms[st.room], rep)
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
    if face_textures is not None:
        face_textures += B.face_textures
    return B.mesh(atlas)


def _stair_faces(B: _MeshBuilder, st: Stair, room: Room, rep: float) -> None:
    d = st.direction
    ax = 0 if d[0] else 1
    lat_ax = 1 - ax
    rise, n = st.rise, st.steps
    (rx0, ry0), (rx1, ry1) = room.box
    room_lo, room_hi = np.array([rx0, ry0]), np.array([rx1, ry1])
    down = np.zeros(3)
    down[ax] = -d[ax]
    for k, tread in enumerate(st.treads(), start=1):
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
    (lx0, ly0), (lx1, ly1) = st.landing.box
    H = st.landing.z
    B.face([lx0, ly0, H], [lx1, ly1, H], [0, 0, 1], "concrete", rep)
    lo2, hi2 = np.array([lx0, ly0]), np.array([lx1, ly1])
    (fx0, fy0), (fx1, fy1) = st.footprint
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


def _seat_faces(B: _MeshBuilder, seat: Seat) -> None:
    """A chair (seat board, four legs, backrest) or a bench (top board on two end panels),
    built in the seat's frame (+x = facing) and turned by its yaw."""
    w, dpt = seat.size
    h = seat.height
    yaw = seat.yaw
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    tf = (rot, np.array([seat.top_centre[0], seat.top_centre[1], 0.0]))
    hx, hy = dpt / 2, w / 2
    if seat.kind == "chair":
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
