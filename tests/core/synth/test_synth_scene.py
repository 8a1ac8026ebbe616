"""The procedural indoor scene of `hps synth`: layout, textured mesh, scan and scene.json."""

import json
from collections import deque
from dataclasses import asdict

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from hps_core.geometry.scene_io import load_scene
from hps_core.geometry.scene_summary import summarize_scene
from hps_core.synth.scene.build import generate_scene, write_scene
from hps_core.synth.scene.layout import Landing, Room, SceneLayout, Seat, Stair
from hps_core.synth.scene.params import PRESETS
from hps_core.synth.scene.placement import make_layout
from hps_core.synth.scene.scan import sample_scan

SEED = 11


@pytest.fixture(scope="module")
def tiny():
    return generate_scene(SEED, "tiny")


@pytest.fixture(scope="module")
def scan(tiny):
    return sample_scan(tiny[0], 0.01, SEED)


def reachable(grid, start) -> np.ndarray:
    """(ny, nx) bool: the cells a walker reaches from ``start`` over steps of at most max_step."""
    ny, nx = grid.walkable.shape
    seen = np.zeros_like(grid.walkable)
    seen[start] = True
    todo = deque([start])
    while todo:
        iy, ix = todo.popleft()
        for jy, jx in ((iy + 1, ix), (iy - 1, ix), (iy, ix + 1), (iy, ix - 1)):
            if (
                0 <= jy < ny
                and 0 <= jx < nx
                and grid.walkable[jy, jx]
                and not seen[jy, jx]
                and abs(grid.floor_z[jy, jx] - grid.floor_z[iy, ix]) <= grid.max_step + 1e-9
            ):
                seen[jy, jx] = True
                todo.append((jy, jx))
    return seen


def cells_in(grid, box) -> np.ndarray:
    c = grid.centres()
    (x0, y0), (x1, y1) = box
    return (c[..., 0] > x0) & (c[..., 0] < x1) & (c[..., 1] > y0) & (c[..., 1] < y1)


def distance_to_mesh(mesh, points) -> np.ndarray:
    tri = np.asarray(mesh.triangles)
    out = []
    for p in points:
        closest = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), axis=0))
        out.append(np.linalg.norm(closest - p, axis=1).min())
    return np.array(out)


def test_same_seed_gives_identical_files_and_the_glb_keeps_its_texture(tmp_path):
    a = write_scene(tmp_path / "a", SEED, "tiny", spacing=0.02)
    b = write_scene(tmp_path / "b", SEED, "tiny", spacing=0.02)
    assert a == b and a["rooms"] >= 2 and a["stairs"] >= 1
    for name in ("scene/mesh.glb", "scene/scan.ply", "gt/scene.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert not list((tmp_path / "a").rglob(".*tmp*"))  # no temporaries left behind

    glb = summarize_scene(tmp_path / "a" / "scene" / "mesh.glb")
    assert glb["colours"] == ["texture"] and glb["faces"] == a["faces"]
    loaded = load_scene(tmp_path / "a" / "scene" / "mesh.glb")
    geom = list(loaded.geometry.values())[0] if isinstance(loaded, trimesh.Scene) else loaded
    assert geom.visual.kind == "texture"
    image = geom.visual.material.baseColorTexture
    mesh, _ = generate_scene(SEED, "tiny")
    assert image.size == mesh.visual.material.baseColorTexture.size
    assert np.array_equal(np.asarray(image.convert("RGB")), np.asarray(mesh.visual.material.baseColorTexture))
    assert np.allclose(geom.visual.uv, mesh.visual.uv, atol=1e-6)
    assert np.allclose(geom.vertices, mesh.vertices, atol=1e-5)  # back in the Z-up world frame

    ply = summarize_scene(tmp_path / "a" / "scene" / "scan.ply")
    assert ply["kind"] == "point cloud" and ply["points"] == a["points"] and ply["colours"] == ["vertex"]
    assert abs(a["points"] - a["area_m2"] / 0.02**2) < 0.03 * a["points"]  # N ~ area / spacing^2
    header = (tmp_path / "a" / "scene" / "scan.ply").read_bytes()[:400].decode("ascii", "replace")
    assert "binary_little_endian" in header and "property float nz" in header and "property uchar blue" in header

    layout = SceneLayout.from_json((tmp_path / "a" / "gt" / "scene.json").read_text())
    assert layout.to_json() == (tmp_path / "a" / "gt" / "scene.json").read_text()


def test_same_seed_same_arrays_and_other_seeds_other_layouts(tiny, scan):
    mesh, layout = tiny
    mesh2, layout2 = generate_scene(SEED, "tiny")
    assert layout2.to_json() == layout.to_json()
    assert np.array_equal(mesh2.vertices, mesh.vertices) and np.array_equal(mesh2.faces, mesh.faces)
    points, colours, normals = sample_scan(mesh2, 0.01, SEED)
    assert np.array_equal(points, scan[0]) and np.array_equal(colours, scan[1]) and np.array_equal(normals, scan[2])
    assert points.dtype == np.float32 and colours.dtype == np.uint8 and normals.dtype == np.float32
    others = {make_layout(s, "tiny", PRESETS["tiny"]).to_json() for s in (1, 2, 3)}
    assert len(others | {layout.to_json()}) == 4


def test_rooms_seats_and_stairs_round_trip_through_scene_json(tiny):
    _, layout = tiny
    text = layout.to_json()
    data = json.loads(text)
    # scene.json holds one dict per record, keyed by its fields.
    assert set(data["rooms"][0]) == {"id", "box", "polygon", "floor_z", "ceiling_z", "textures"}
    assert set(data["seats"][0]) == {"id", "kind", "room", "top_centre", "height", "size", "yaw", "facing", "approach"}
    assert set(data["stairs"][0]) == {
        "id",
        "room",
        "footprint",
        "direction",
        "width",
        "rise",
        "going",
        "steps",
        "bottom_z",
        "top_z",
        "landing",
    }
    assert set(data["stairs"][0]["landing"]) == {"box", "z"}
    assert data["rooms"] == [asdict(r) for r in layout.rooms]
    assert data["seats"] == [asdict(s) for s in layout.seats]
    assert data["stairs"] == [asdict(s) for s in layout.stairs]

    back = SceneLayout.from_json(text)
    assert all(isinstance(r, Room) for r in back.rooms) and all(isinstance(s, Seat) for s in back.seats)
    assert all(isinstance(s, Stair) and isinstance(s.landing, Landing) for s in back.stairs)
    assert back.rooms == layout.rooms and back.seats == layout.seats and back.stairs == layout.stairs
    assert back.to_json() == text


def test_presets_have_enough_rooms():
    assert len(make_layout(SEED, "tiny", PRESETS["tiny"]).rooms) >= 2
    assert len(make_layout(SEED, "demo", PRESETS["demo"]).rooms) >= 3
    bench = make_layout(SEED, "bench", PRESETS["bench"])
    assert len(bench.rooms) >= 4 and len(bench.stairs) >= 1


@pytest.mark.parametrize("seed", [SEED, 4, 5])
def test_every_room_reachable_through_the_doorways(seed):
    layout = make_layout(seed, "demo", PRESETS["demo"])
    grid = layout.grid
    start = tuple(np.argwhere(grid.walkable)[0])
    seen = reachable(grid, start)
    assert seen.sum() == grid.walkable.sum()  # one connected walkable region
    for room in layout.rooms:
        assert (seen & cells_in(grid, room.box)).sum() > 50, room.id
    for door in layout.doorways:
        assert door["width"] >= 0.9 and door["height"] >= 2.0
        assert seen[grid.index(door["centre"][:2])], door  # people pass through the middle of the doorway
    # Walls are not walkable: the cells on a shared wall's line, away from its doorways, are blocked.
    t = layout.wall_thickness
    c = grid.centres()
    on_walls = np.zeros_like(grid.walkable)
    for room in layout.rooms:
        (x0, y0), (x1, y1) = room.box
        on_walls |= (np.abs(c[..., 0] - (x0 - t / 2)) < t / 2) & (c[..., 1] > y0) & (c[..., 1] < y1)
    door_zone = np.zeros_like(on_walls)
    for door in layout.doorways:
        door_zone |= np.hypot(c[..., 0] - door["centre"][0], c[..., 1] - door["centre"][1]) < door["width"]
    assert not (grid.walkable & on_walls & ~door_zone).any()


def test_the_doorways_are_open_in_the_mesh(tiny):
    mesh, layout = tiny
    for door in layout.doorways:
        centre = np.array([door["centre"][0], door["centre"][1], 1.0])
        # The nearest surfaces are the jambs, half a doorway away.
        assert distance_to_mesh(mesh, [centre])[0] >= door["width"] / 2 - 1e-6


def test_seats_stand_on_the_floor_and_can_be_reached(tiny):
    mesh, layout = tiny
    grid = layout.grid
    seen = reachable(grid, tuple(np.argwhere(grid.walkable)[0]))
    assert {s.kind for s in layout.seats} == {"chair", "bench"}
    v = np.asarray(mesh.vertices)
    for seat in layout.seats:
        assert 0.38 <= seat.height <= 0.55
        floor_z = layout.rooms[seat.room].floor_z
        assert seat.top_centre[2] == pytest.approx(floor_z + seat.height)
        assert seen[grid.index(seat.approach)], seat  # a person can walk up to it
        # The approach spot is in front of the seat, where the seated person looks.
        to_approach = np.subtract(seat.approach, seat.top_centre[:2])
        assert np.dot(to_approach, seat.facing) > seat.size[1] / 2
        # In the seat's frame: the mesh under its top.
        yaw = seat.yaw
        d = v[:, :2] - seat.top_centre[:2]
        u = d @ [np.cos(yaw), np.sin(yaw)]
        w = d @ [-np.sin(yaw), np.cos(yaw)]
        width, depth = seat.size
        under = (np.abs(u) <= depth / 2 + 1e-6) & (np.abs(w) <= width / 2 + 1e-6)
        # Its legs or end panels: upright faces from the floor to just under the top board.
        fz = v[mesh.faces, 2]
        support = (
            under[mesh.faces].all(axis=1)
            & (np.abs(fz.min(axis=1) - floor_z) < 1e-6)
            & (fz.max(axis=1) > seat.top_centre[2] - 0.07)
        )
        assert support.sum() >= 8, seat
        top = under & (np.abs(v[:, 2] - seat.top_centre[2]) < 1e-6)
        assert top.sum() >= 4, seat
        # Nobody stands inside a seat.
        iy, ix = grid.index(seat.top_centre[:2])
        assert not grid.walkable[iy, ix]


def test_the_stair_climbs_to_a_walkable_landing(tiny):
    mesh, layout = tiny
    grid = layout.grid
    assert layout.stairs
    seen = reachable(grid, tuple(np.argwhere(grid.walkable & (grid.floor_z == 0))[0]))
    for st in layout.stairs:
        assert 0.15 <= st.rise <= 0.2 and st.steps >= 2 and st.going >= 0.25 and st.width >= 0.9
        assert st.top_z == pytest.approx(st.bottom_z + st.steps * st.rise)
        assert st.landing.z == st.top_z
        landing = cells_in(grid, st.landing.box)
        assert np.allclose(grid.floor_z[landing], st.top_z)
        assert (seen & landing).sum() > 20  # walked up from the floor of the rooms
        # Every tread height shows up on the walk, one rise at a time.
        on_flight = cells_in(grid, st.footprint) & seen
        heights = np.unique(np.round(grid.floor_z[on_flight] / st.rise).astype(int))
        assert list(heights) == list(range(1, st.steps))
        # The mesh has the landing's top at that height.
        (x0, y0), (x1, y1) = st.landing.box
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, st.top_z])
        assert distance_to_mesh(mesh, [centre])[0] < 1e-6
        assert distance_to_mesh(mesh, [centre - [0, 0, 0.05]])[0] == pytest.approx(0.05, abs=1e-6)


@pytest.mark.parametrize("spacing", [0.01, 0.02])
def test_scan_spacing(tiny, scan, spacing):
    mesh, layout = tiny
    points, colours, normals = scan if spacing == 0.01 else sample_scan(mesh, spacing, SEED)
    assert abs(len(points) - mesh.area / spacing**2) < 0.02 * len(points)
    rng = np.random.default_rng(0)
    for surface in (normals[:, 2] > 0.99, np.abs(normals[:, 0]) > 0.99):  # floors and walls
        p = points[surface]
        tree = cKDTree(p)
        dist, _ = tree.query(p[rng.choice(len(p), 5000, replace=False)], k=2)
        assert abs(np.median(dist[:, 1]) / spacing - 1) < 0.3


def test_scan_lies_on_the_mesh_with_texture_colours(tiny, scan):
    mesh, layout = tiny
    points, colours, normals = scan
    pick = np.random.default_rng(1).choice(len(points), 200, replace=False)
    assert distance_to_mesh(mesh, points[pick].astype(np.float64)).max() < 1e-5
    assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)
    # Colours come from the textures: many per surface, not one per surface.
    assert len(np.unique(colours[::20], axis=0)) > 1000  # against ~20 surfaces
    room = layout.rooms[0]
    floor = (
        (normals[:, 2] > 0.99)
        & (points[:, 2] == 0)
        & (points[:, 0] > room.box[0][0])
        & (points[:, 0] < room.box[1][0])
        & (points[:, 1] > room.box[0][1])
        & (points[:, 1] < room.box[1][1])
    )
    assert len(np.unique(colours[floor], axis=0)) > 500


def test_orb_finds_features_on_the_textures_and_on_a_scanned_wall(tiny):
    mesh, layout = tiny
    orb = cv2.ORB_create(nfeatures=3000)
    atlas = np.asarray(mesh.visual.material.baseColorTexture)
    T = PRESETS["tiny"].texture_px
    cols = atlas.shape[1] // T
    for i, name in enumerate(layout.textures):
        if name.startswith("poster"):
            continue
        tile = atlas[(i // cols) * T : (i // cols + 1) * T, (i % cols) * T : (i % cols + 1) * T]
        assert len(orb.detect(cv2.cvtColor(tile, cv2.COLOR_RGB2GRAY), None)) > 200, name
    # The scan of one wall, projected to an image at 7.5 mm a pixel: what a photo would see.
    x0 = layout.rooms[0].box[0][0]
    wall = np.nonzero((mesh.face_normals[:, 0] > 0.99) & (np.abs(mesh.triangles_center[:, 0] - x0) < 1e-6))[0]
    p, c, _ = sample_scan(mesh.submesh([wall], append=True), 0.005, SEED)
    res = 0.0075
    u = ((p[:, 1] - p[:, 1].min()) / res).astype(int)
    v = ((p[:, 2].max() - p[:, 2]) / res).astype(int)
    image = np.zeros((v.max() + 1, u.max() + 1, 3), np.uint8)
    image[v, u] = c
    assert (image.sum(axis=2) == 0).mean() < 0.01  # the scan covers the wall without holes
    assert len(orb.detect(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), None)) > 200


def test_textures_keep_their_physical_scale(tiny):
    mesh, layout = tiny
    # Along every face, texture pixels per metre are the same: one tile per texture_repeat_m.
    params = PRESETS["tiny"]
    H, W = np.asarray(mesh.visual.material.baseColorTexture).shape[:2]
    uv = mesh.visual.uv[mesh.faces] * [W, H]  # (F, 3, 2) pixels
    tri = mesh.triangles
    ratio = np.linalg.norm(uv[:, 1] - uv[:, 0], axis=1) / np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1)
    x0 = layout.rooms[0].box[0][0]
    floors = np.abs(tri[..., 2]).max(axis=1) < 1e-9
    wall = (mesh.face_normals[:, 0] > 0.99) & (np.abs(mesh.triangles_center[:, 0] - x0) < 1e-6)
    walls_and_floors = floors | wall
    assert floors.sum() > 10 and wall.sum() > 4
    expected = (params.texture_px - 2) / params.texture_repeat_m
    assert np.allclose(ratio[walls_and_floors], expected, rtol=1e-3)


def test_bad_arguments_raise(tmp_path, tiny):
    with pytest.raises(ValueError, match="preset"):
        generate_scene(1, "huge")
    with pytest.raises(ValueError, match="preset"):
        write_scene(tmp_path, 1, "huge")
    for spacing in (0.004, 0.03, 0.0):
        with pytest.raises(ValueError, match="spacing"):
            write_scene(tmp_path, 1, "tiny", spacing=spacing)
        with pytest.raises(ValueError, match="spacing"):
            sample_scan(tiny[0], spacing, 1)
    assert not (tmp_path / "scene").exists()
