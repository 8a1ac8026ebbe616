"""``hps map``: the localization database (:mod:`hps_core.localization.database`) of a scene.

Three ways to get the 3D point of each database keypoint:

- **scan** (the paper's way): the database photos have known intrinsics
  (``cameras.json``) and poses (``poses.json``) in the scan's frame. Each photo and the
  scan's splat rendering from the same camera (:mod:`hps_core.geometry.splat`, a point-index
  map) are undistorted onto one perspective camera (images bilinearly, index maps by
  nearest neighbour); keypoints are detected on the undistorted photo, and each is
  lifted onto its keypoint ray at the depth of the scan point seen at that pixel.
  Keypoints whose 3x3 neighbourhood spans a depth edge, or sees no scan point, are
  dropped: their depth is ambiguous.
- **colmap**: an existing COLMAP sparse model of the photos. Our keypoints are matched
  between co-visible images, verified, and triangulated with the model's fixed poses
  (``pycolmap.triangulate_points``); the 3D point of a keypoint is its track's point.
- **sfm**: no scan and no model: incremental SfM with pycolmap on our keypoints and
  matches. The database is then in the SfM model's own frame and scale. The model is
  kept beside the database (``<out>.sfm/``) to open in COLMAP.

Rebuilds are incremental in scan mode: an image whose photo, camera, pose, scan and
settings are unchanged is copied from the previous database instead of recomputed.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hps_core.atomic import write_atomic
from hps_core.config import MapSection
from hps_core.errors import InputError, read_json, require_file
from hps_core.geometry.camera import Camera
from hps_core.geometry.pose_error import apply_similarity, pose_errors, pose_similarity
from hps_core.geometry.scene_io import load_scan
from hps_core.geometry.splat import render_splats, undistort_image, undistort_index_map, undistortion_maps
from hps_core.localization.database import DbImage, FeatureDatabase
from hps_core.localization.features import Features, make_extractor, to_colmap_pixels
from hps_core.localization.lifting import lift_keypoints, perspective_target
from hps_core.localization.matching import make_matcher, takes_features
from hps_core.localization.retrieval import RETRIEVALS, image_describer, top_k, train_codebook, vlad
from hps_core.media.images import list_images, read_rgb
from hps_core.outputs import pose_from_json
from hps_core.progress import Progress


def extractor_for(conf: MapSection, model: bool = False):
    """The extractor of scan mode, or with ``model`` of the colmap and sfm modes (more keypoints:
    only those in a track enter the database)."""
    keypoints = conf.model_max_keypoints if model else conf.max_keypoints
    extra = {"contrast_threshold": conf.sift_contrast} if conf.extractor == "sift" else {}
    return make_extractor(conf.extractor, conf.weights_dir, max_keypoints=keypoints, **extra)


def _file_stamp(path: Path) -> list:
    st = Path(path).stat()
    return [st.st_size, st.st_mtime_ns]


def _stamp(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _progress(total: int, desc: str, log=print):

    return Progress(desc, total=total, unit="photo", log=log)


# ---------------------------------------------------------------- scan mode


def map_scan(
    scan_path: Path,
    images_dir: Path,
    cameras_path: Path,
    poses_path: Path,
    out: Path,
    conf: MapSection,
    figure_dir: Path | None = None,
    log=print,
) -> dict:

    started = time.perf_counter()
    require_file(scan_path)
    cameras_json = read_json(cameras_path, "cameras")
    poses_json = read_json(poses_path, "poses")
    try:
        cameras = {k: Camera(v["model"], v["width"], v["height"], v["params"]) for k, v in cameras_json.items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(cameras_path, f"not a cameras.json ({{name: camera.json entry}}): {exc}") from None
    poses: dict[str, tuple[str, np.ndarray]] = {}
    for name, p in poses_json.items():
        try:
            if p["camera"] not in cameras:
                raise InputError(poses_path, f"{name}: camera {p['camera']!r} is not in {cameras_path}")
            poses[name] = (p["camera"], pose_from_json(p))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(poses_path, f"{name}: not a pose ({{camera, position, quaternion}}): {exc}") from None
    if not poses:
        raise InputError(poses_path, "no posed images")
    for name in poses:
        require_file(Path(images_dir) / name)

    points, colors = load_scan(scan_path)
    log(f"scan {scan_path}: {len(points):,} points; {len(poses)} photos from {len(cameras)} camera(s)")
    extractor = extractor_for(conf)
    settings = {
        "extractor": extractor.name,
        **extractor.conf,
        "depth_tolerance": conf.depth_tolerance,
        "fisheye_fov_deg": conf.fisheye_fov_deg,
        "point_size": conf.point_size_m,
    }
    scan_stamp = _file_stamp(scan_path)
    previous = _previous(out, "scan")
    previous_images = {im.name: im for im in previous.images} if previous else {}
    targets = {k: perspective_target(c, fisheye_fov_deg=conf.fisheye_fov_deg) for k, c in cameras.items()}
    maps = {k: undistortion_maps(c, targets[k]) for k, c in cameras.items()}
    images, reused = [], 0
    bar = _progress(len(poses), "map (scan)", log)
    for name in sorted(poses):
        cam_name, cam_to_world = poses[name]
        stamp = _stamp(
            _file_stamp(Path(images_dir) / name), cameras_json[cam_name], cam_to_world.tolist(), scan_stamp, settings
        )
        old = previous_images.get(name)
        if old is not None and old.stamp == stamp:
            images.append(old)
            reused += 1
            bar.update()
            continue
        camera, target = cameras[cam_name], targets[cam_name]
        photo = read_rgb(Path(images_dir) / name)
        if photo.shape[:2] != (camera.height, camera.width):
            raise InputError(
                Path(images_dir) / name,
                f"is {photo.shape[1]}x{photo.shape[0]}, but camera {cam_name!r} is {camera.width}x{camera.height}",
            )
        rendered, index, _ = render_splats(points, colors, camera, cam_to_world, point_size=conf.point_size_m)
        flat = undistort_image(photo, maps[cam_name])
        flat_index = undistort_index_map(index, maps[cam_name])
        feats = extractor(flat)
        keep, world = lift_keypoints(feats.keypoints, flat_index, points, target, cam_to_world, conf.depth_tolerance)
        f = feats.subset(keep)
        images.append(
            DbImage(
                name,
                f.keypoints,
                f.descriptors.astype(np.float16),
                world[keep].astype(np.float32),
                target.to_json(),
                cam_to_world,
                stamp,
            )
        )
        if figure_dir is not None:
            _write_side_by_side(Path(figure_dir) / f"{Path(name).stem}.jpg", photo, rendered)
        bar.update()
    bar.close()
    db = FeatureDatabase(
        "scan",
        "scene",
        {"name": extractor.name, **extractor.conf},
        images,
        meta={"source": str(scan_path), "images": str(images_dir), "settings": settings},
    )

    def undistorted_photo(name):
        return undistort_image(read_rgb(Path(images_dir) / name), maps[poses[name][0]])

    _finalize(db, conf, undistorted_photo, log, previous)
    db.save(out)
    kept = [len(im.keypoints) for im in images]
    summary = {
        "mode": "scan",
        "images": len(images),
        "reused": reused,
        "keypoints_3d": int(sum(kept)),
        "median_keypoints_3d": float(np.median(kept)),
        "seconds": round(time.perf_counter() - started, 2),
    }
    log(
        f"wrote {out}: {summary['images']} images ({reused} unchanged), {summary['keypoints_3d']:,} keypoints "
        f"with 3D points (median {summary['median_keypoints_3d']:.0f} per image)"
    )
    return summary


def _write_side_by_side(path: Path, photo: np.ndarray, rendered: np.ndarray) -> None:

    path.parent.mkdir(parents=True, exist_ok=True)
    both = np.concatenate([photo, rendered], axis=1)
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(both, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    write_atomic(path, jpg.tobytes())


def _finalize(db: FeatureDatabase, conf: MapSection, photo_of, log, previous: FeatureDatabase | None = None) -> None:
    """The retrieval index of ``db``: VLAD of its descriptors, or with ``map.retrieval``
    netvlad the global descriptor of each image ``photo_of(name)`` (the rows of ``previous``
    reused for images it holds unchanged, described the same way)."""
    if RETRIEVALS[conf.retrieval] == "descriptors":
        db.retrieval = {"name": conf.retrieval}
        db.finalize(conf.codebook_size)
        return
    describe = image_describer(conf.retrieval, conf.weights_dir)
    db.retrieval = {"name": describe.name, **describe.conf}
    old = {}
    if previous is not None and previous.retrieval == db.retrieval:
        old = {im.name: (im.stamp, row) for im, row in zip(previous.images, previous.global_descriptors)}
    rows = []
    bar = _progress(len(db.images), f"retrieval ({describe.name})", log)
    for im in db.images:
        stamp, row = old.get(im.name, (None, None))
        rows.append(row.astype(np.float32) if stamp == im.stamp and im.stamp else describe(photo_of(im.name)))
        bar.update()
    bar.close()
    db.finalize(conf.codebook_size, global_descriptors=np.stack(rows))


def _previous(out: Path, mode: str) -> FeatureDatabase | None:
    """The database being rebuilt, when it exists, is readable and was built the same way."""
    if not Path(out).exists():
        return None
    try:
        db = FeatureDatabase.load(out)
    except InputError:
        return None
    return db if db.mode == mode else None


# ---------------------------------------------------------------- COLMAP modes


def _extract_all(images_dir: Path, names: list[str], extractor, log) -> dict[str, Features]:
    feats = {}
    bar = _progress(len(names), "features", log)
    for name in names:
        feats[name] = extractor(read_rgb(Path(images_dir) / name))
        bar.update()
    bar.close()
    return feats


def _retrieval_pairs(names: list[str], feats: dict[str, Features], per_image: int, codebook_size: int) -> set:

    desc = np.concatenate([feats[n].descriptors for n in names])
    codebook = train_codebook(desc, min(codebook_size, max(2, len(desc) // 20)))
    g = np.stack([vlad(feats[n].descriptors, codebook) for n in names])
    pairs = set()
    for i in range(len(names)):
        for j in top_k(g[i], g, per_image + 1):
            if j != i:
                pairs.add((min(i, j), max(i, j)))
    return pairs


def _match_into(
    db_path: Path,
    pairs_path: Path,
    names: list[str],
    feats: dict[str, Features],
    pairs: set,
    conf: MapSection,
) -> int:
    """Write the keypoints and the matches of ``pairs`` (index pairs into ``names``) into the
    COLMAP database whose images already exist; returns the number of matches."""
    import pycolmap  # pycolmap: heavy  # noqa: PLC0415

    match = make_matcher(conf.matcher, conf.ratio, extractor=conf.extractor, weights_dir=conf.weights_dir)
    side = (lambda f: f) if takes_features(match) else (lambda f: f.descriptors)
    total = 0
    with pycolmap.Database.open(str(db_path)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        for name in names:
            db.write_keypoints(ids[name], to_colmap_pixels(feats[name].keypoints).astype(np.float32))
        lines = []
        for i, j in sorted(pairs):
            a, b = names[i], names[j]
            m = match(side(feats[a]), side(feats[b]))
            if len(m) >= 15:
                db.write_matches(ids[a], ids[b], m.astype(np.uint32))
                lines.append(f"{a} {b}")
                total += len(m)
    Path(pairs_path).write_text("\n".join(lines) + "\n")
    return total


def _scaled_px(threshold: float, long_side: int) -> float:
    """One of COLMAP's pixel thresholds, whose defaults suit photos of 1024 pixels and more,
    for photos whose longer side is ``long_side``: shrunk with smaller photos (as localize's
    threshold is), to one pixel at least."""
    return max(1.0, threshold * min(1.0, long_side / 1024))


def _db_images_from_model(rec, feats: dict[str, Features], names: list[str]) -> list[DbImage]:
    images = []
    for image in rec.images.values():
        if image.name not in feats or not image.has_pose:
            continue
        f = feats[image.name]
        if image.num_points2D() != len(f):  # the model's 2D points must be our keypoints, in order
            raise RuntimeError(f"{image.name}: the model has {image.num_points2D()} 2D points, we wrote {len(f)}")
        ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in image.points2D], dtype=np.int64)
        keep = np.nonzero(ids >= 0)[0]
        xyz = np.array([rec.points3D[int(k)].xyz for k in ids[keep]], dtype=np.float32).reshape(-1, 3)
        cam = rec.cameras[image.camera_id]
        images.append(
            DbImage(
                image.name,
                f.keypoints[keep],
                f.descriptors[keep].astype(np.float16),
                xyz,
                {
                    "model": cam.model.name,
                    "width": cam.width,
                    "height": cam.height,
                    "params": [float(p) for p in cam.params],
                },
                _cam_to_world(image),
            )
        )
    images.sort(key=lambda im: names.index(im.name))
    return images


def _sfm_model(work: Path, images_dir: Path, long_side: int, conf: MapSection, log):
    """The best model of SfM (pycolmap) on the verified matches in ``work/database.db``, or
    None when no run registered anything.

    COLMAP's incremental mapper refines the focal length in every bundle adjustment, from
    its first two-view model on. Photos taken walking forward (a street, a corridor) barely
    constrain it there: on the 29 Lund photos the first pair's focal length flew from 1,035
    (EXIF) to between 387 and 6,900 pixels and most seeds registered 2 or 3 photos;
    pycolmap's own pipeline, on its own features, registered 29 with one seed of 8, 28 with
    another, and 2 or 3 with the other six, and both of its fullest models hold wrong poses
    (jumps of 30 and 105 degrees between neighbouring photos). A fixed focal length that is
    a few per cent off breaks other scenes instead: 40 photos orbiting a room, mapped at 192
    pixels where the truth is 200, come out 16 cm and 1.6 degrees off at the median (7 mm
    and 0.1 degrees with COLMAP's way). And where no pair of forward-walking photos passes
    the mapper's initialization constraints, it relaxes them and can start from a pair
    whose relative pose is wrong: on the Lund photos every incremental run with a fixed
    focal length started from photos 21 and 23 and turned 22 to 29 by 81 degrees against
    the rest, a model whose runs all agree.

    So incremental SfM runs ``sfm_seeds`` times (seeded) COLMAP's way, and as many times
    with the focal length fixed at the EXIF value and at each of ``sfm_focal_factors``
    times the longer side; global SfM (GLOMAP, ``pycolmap.global_mapping``: rotation
    averaging, then global positioning, no initial pair) runs once at each of those focal
    lengths (``sfm_global``). A bundle adjustment then frees each model's focal length and
    distortion. The model kept has the most photos whose pose another run confirms (within
    5 degrees and 5 % of the scene, once the two are brought together by a similarity), less
    twice those that another run has and none confirms, less twice the strong photo pairs
    whose verified matches its poses do not explain (``_unexplained_by``); then the most
    photos registered; then the lowest reprojection error. Its unconfirmed photos, and those
    whose every strong pair it leaves unexplained, are then taken out of it. Wrong poses
    (a stretch of photos, or one photo turned 51 degrees in a model otherwise right, as in
    most runs on COLMAP's features) are rarely alike in two runs, and never explain the
    matches that the two-view geometry verified."""
    import pycolmap  # pycolmap: heavy  # noqa: PLC0415

    database = str(work / "database.db")
    with pycolmap.Database.open(database) as db:
        (camera,) = db.read_all_cameras()  # import_images(CameraMode.SINGLE): one camera
    focals = [float(camera.params[0])] if camera.has_prior_focal_length else []
    for factor in conf.sfm_focal_factors:
        if all(abs(factor * long_side - f) > 0.05 * f for f in focals):
            focals.append(factor * long_side)
    models, runs = [], []

    def keep(found, label: str) -> None:
        runs.append(label)
        if not found:
            runs[-1] += "0"
            return
        rec = max(found.values(), key=lambda r: r.num_reg_images())
        ba = pycolmap.BundleAdjustmentOptions()
        ba.print_summary = False
        pycolmap.bundle_adjustment(rec, ba)  # focal length and distortion free
        error = rec.compute_mean_reprojection_error()
        runs[-1] += f"{rec.num_reg_images()}"
        if np.isfinite(error) and error < 1e3:  # else the bundle adjustment diverged
            models.append((rec, error, label.rstrip(": ")))
            runs[-1] += f" at {error:.2f} px"

    for focal in [None, *focals]:  # None: COLMAP's way, the focal length refined from the start
        if focal is not None:
            camera.params = [focal, *camera.params[1:]]
            camera.has_prior_focal_length = True
        with pycolmap.Database.open(database) as db:
            db.update_camera(camera)
        for seed in range(max(1, conf.sfm_seeds)):
            options = pycolmap.IncrementalPipelineOptions()
            options.random_seed = seed  # the mapper's and the triangulator's RANSAC
            options.num_threads = conf.threads
            options.ba_refine_focal_length = options.ba_refine_extra_params = focal is None
            # The model keeps an observation within this many pixels of its point. COLMAP's 4
            # pixels are 13 pixels of a 1024-pixel photo on a 320-pixel one: matches between two
            # copies of a repeated texture (a tiled floor, a wallpaper) then stay in the model
            # as observations of the wrong point, bend the bundle adjustment, and can register a
            # run of photos onto the wrong copy.
            options.mapper.filter_max_reproj_error = _scaled_px(options.mapper.filter_max_reproj_error, long_side)
            sparse = work / f"sparse_{len(runs)}"
            sparse.mkdir()
            found = pycolmap.incremental_mapping(database, str(images_dir), str(sparse), options)
            keep(found, f"{'free' if focal is None else f'{focal:.0f}'}, {seed}: ")
        if focal is not None and conf.sfm_global:
            options = pycolmap.GlobalPipelineOptions()
            options.random_seed, options.num_threads = 0, conf.threads
            sparse = work / f"sparse_{len(runs)}"
            sparse.mkdir()
            try:
                found = pycolmap.global_mapping(database, str(images_dir), str(sparse), options)
            except (RuntimeError, ValueError) as exc:  # one run that cannot start leaves the others
                log(f"SfM: the global run at {focal:.0f} px failed: {exc}")
                found = {}
            keep(found, f"{focal:.0f}, global: ")
    if not models:
        log("SfM runs (focal, seed: registered): " + "; ".join(runs))
        return None
    pairs = _strong_pairs(database)
    poses = [_model_poses(rec) for rec, *_ in models]
    confirmed = [{n for q in poses if q is not p for n in _agreeing(p, q)} for p in poses]
    contradicted = [(set(p) & {n for q in poses if q is not p for n in q}) - c for p, c in zip(poses, confirmed)]
    unexplained = [
        _unexplained_by(p, next(iter(rec.cameras.values())), pairs, long_side) for p, (rec, *_) in zip(poses, models)
    ]
    # A photo whose pose no other run confirms, where another run has the photo, is wrong here
    # or in every other run (one photo turned 51 degrees in a model otherwise right, say). It
    # counts twice against the model: a photo left out of the database only goes unused, a
    # wrong one misplaces its points. So does a strong pair left unexplained: one of its
    # photos at least is posed wrong.
    scores = [
        (len(c) - 2 * len(w) - 2 * len(u), rec.num_reg_images(), -error)
        for c, w, u, (rec, error, _) in zip(confirmed, contradicted, unexplained, models)
    ]
    best = max(range(len(models)), key=lambda i: scores[i])
    rec, _, kept = models[best]
    both = [(a, b) for a, b, *_ in pairs if a in poses[best] and b in poses[best]]
    explained = {n for a, b in set(both) - set(unexplained[best]) for n in (a, b)}
    isolated = {n for pair in unexplained[best] for n in pair} - explained
    for image in list(rec.images.values()):
        if image.name in contradicted[best] | isolated:
            rec.deregister_frame(image.frame_id)
    log(
        "SfM runs (focal, seed: registered): "
        + "; ".join(runs)
        + f"; kept the model of {rec.num_reg_images()} photos ({kept}), {len(confirmed[best])} of them posed alike by "
        + "another run"
        + (
            f", less {', '.join(sorted(contradicted[best]))}, posed unlike every other run"
            if contradicted[best]
            else ""
        )
        + (
            "; its poses do not explain the verified matches of "
            + ", ".join(f"{a} and {b}" for a, b in unexplained[best])
            + (
                f" (left out: {', '.join(sorted(isolated))}, none of whose strong pairs they explain)"
                if isolated
                else ""
            )
            if unexplained[best]
            else ""
        )
    )
    return rec


def _strong_pairs(database: str, min_inliers: int = 30) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(name a, name b, (N, 2) keypoints in a, (N, 2) in b) of the photo pairs whose
    two-view geometry verified at least ``min_inliers`` matches, from a COLMAP database."""
    import pycolmap  # pycolmap: heavy  # noqa: PLC0415

    with pycolmap.Database.open(database) as db:
        names = {im.image_id: im.name for im in db.read_all_images()}
        keypoints = {i: db.read_keypoints(i)[:, :2] for i in names}
        pair_ids, geometries = db.read_two_view_geometries()
    pairs = []
    for pair_id, geometry in zip(pair_ids, geometries):
        matches = geometry.inlier_matches
        if len(matches) >= min_inliers:
            a, b = pycolmap.pair_id_to_image_pair(pair_id)
            pairs.append((names[a], names[b], keypoints[a][matches[:, 0]], keypoints[b][matches[:, 1]]))
    return pairs


def _unexplained_by(poses: dict, camera, pairs: list, long_side: int, max_px: float = 2.0) -> list[tuple[str, str]]:
    """The strong pairs (``_strong_pairs``) of photos in ``poses`` (name -> (4, 4)
    camera-to-world) whose verified matches their relative pose does not explain, with the
    pycolmap ``camera``: their median Sampson distance to its epipolar geometry exceeds
    ``max_px`` pixels (of a 1024-pixel photo; scaled).

    Every right relative pose satisfies the epipolar constraint of right matches, whatever
    the scene (a plane, a pure rotation), so a verified pair is explained to a fraction of
    a pixel at the median (0.3 px on the Lund photos). A pose turned against the pair's
    (22 against 21 in a wrong Lund model: 81 degrees) leaves it at several pixels."""
    focal = camera.mean_focal_length()
    limit = _scaled_px(max_px, long_side)
    found = []
    for a, b, pa, pb in pairs:
        if a not in poses or b not in poses:
            continue
        b_from_a = np.linalg.solve(poses[b], poses[a])
        rotation, baseline = b_from_a[:3, :3], b_from_a[:3, 3]
        xa = np.c_[camera.cam_from_img(pa), np.ones(len(pa))]
        xb = np.c_[camera.cam_from_img(pb), np.ones(len(pb))]
        if np.linalg.norm(baseline) < 1e-12:  # no baseline at all: the matches are the rotation's transfer
            turned = xa @ rotation.T
            sampson = np.linalg.norm(turned[:, :2] / turned[:, 2:] - xb[:, :2], axis=1)
        else:
            t = baseline / np.linalg.norm(baseline)
            essential = np.cross(np.eye(3), t) @ rotation  # [t]x R (the rows of np.cross: e_i x t)
            ea, eb = xa @ essential.T, xb @ essential
            sampson = np.abs(np.sum(xb * ea, axis=1)) / np.sqrt(
                ea[:, 0] ** 2 + ea[:, 1] ** 2 + eb[:, 0] ** 2 + eb[:, 1] ** 2
            )
        if float(np.median(sampson)) * focal > limit:
            found.append((a, b))
    return found


def _cam_to_world(image) -> np.ndarray:
    """(4, 4) camera-to-world pose of a registered pycolmap image."""
    pose = np.eye(4)
    pose[:3, :4] = image.cam_from_world().inverse().matrix()
    return pose


def _model_poses(rec) -> dict[str, np.ndarray]:
    """Image name -> (4, 4) camera-to-world pose of the registered images of a pycolmap model."""
    return {image.name: _cam_to_world(image) for image in rec.images.values() if image.has_pose}


def _agreeing(a: dict, b: dict, max_deg: float = 5.0, max_share: float = 0.05) -> list[str]:
    """The photos in both models ``a`` and ``b`` that have the same pose in both, once the
    similarity of all of them brings ``a`` onto ``b``: within ``max_deg`` degrees and
    ``max_share`` of ``b``'s extent. Right models agree with each other; a wrong stretch of
    photos (or one photo registered the wrong way) agrees with no right model."""
    common = sorted(set(a) & set(b))
    if len(common) < 3:
        return []
    src, dst = np.stack([a[n] for n in common]), np.stack([b[n] for n in common])
    moved = apply_similarity(src, *pose_similarity(src, dst))
    dpos, drot = pose_errors(moved, dst)
    extent = float(np.ptp(dst[:, :3, 3], axis=0).max())
    return [n for n, ok in zip(common, (drot < max_deg) & (dpos < max_share * extent)) if ok]


def map_sfm(images_dir: Path, out: Path, conf: MapSection, log=print) -> dict:
    """Incremental SfM (pycolmap) on our features. The photos share one camera, whose
    intrinsics (COLMAP's SIMPLE_RADIAL) SfM estimates with the poses."""
    import pycolmap  # pycolmap: heavy  # noqa: PLC0415

    started = time.perf_counter()
    names = list_images(images_dir)
    if len(names) < 3:
        raise InputError(images_dir, f"SfM needs at least 3 images, found {len(names)}")
    extractor = extractor_for(conf, model=True)
    feats = _extract_all(images_dir, names, extractor, log)
    pairs = (
        {(i, j) for i in range(len(names)) for j in range(i + 1, len(names))}
        if len(names) <= conf.exhaustive_below
        else _retrieval_pairs(names, feats, conf.sfm_pairs, conf.codebook_size)
    )
    with tempfile.TemporaryDirectory(prefix="hps_sfm_") as tmp:
        tmp = Path(tmp)
        reader = pycolmap.ImageReaderOptions()
        pycolmap.Database.open(str(tmp / "database.db")).close()  # import_images wants an existing file
        pycolmap.import_images(str(tmp / "database.db"), str(images_dir), pycolmap.CameraMode.SINGLE, names, reader)
        n = _match_into(tmp / "database.db", tmp / "pairs.txt", names, feats, pairs, conf)
        with pycolmap.Database.open(str(tmp / "database.db")) as cdb:
            long_side = max(max(cam.width, cam.height) for cam in cdb.read_all_cameras())
        log(f"{len(pairs)} image pairs, {n:,} matches; verifying")
        verify = pycolmap.TwoViewGeometryOptions()
        verify.ransac.random_seed = 0  # RANSAC seeded here and in the mapper: the same photos, the same model
        pycolmap.verify_matches(str(tmp / "database.db"), str(tmp / "pairs.txt"), verify)
        rec = _sfm_model(tmp, images_dir, long_side, conf, log)
        if rec is None:
            raise InputError(images_dir, "SfM registered no images: do the photos overlap enough?")
        sfm_dir = Path(str(out) + ".sfm")
        if sfm_dir.exists():
            shutil.rmtree(sfm_dir)
        sfm_dir.mkdir(parents=True)
        rec.write(str(sfm_dir))
    (camera,) = rec.cameras.values()
    # The photos' camera as SfM estimated it, for `hps localize --camera` on more of its photos.
    Camera.from_colmap(camera.model.name, camera.width, camera.height, camera.params).save(sfm_dir / "camera.json")
    images = _db_images_from_model(rec, feats, names)
    db = FeatureDatabase(
        "sfm",
        "model",
        {"name": extractor.name, **extractor.conf},
        images,
        meta={
            "source": str(images_dir),
            "model": str(sfm_dir),
            "unregistered": sorted(set(names) - {im.name for im in images}),
        },
    )
    _finalize(db, conf, lambda name: read_rgb(Path(images_dir) / name), log)
    db.save(out)
    summary = {
        "mode": "sfm",
        "images": len(names),
        "registered": len(images),
        "points3d": rec.num_points3D(),
        "seconds": round(time.perf_counter() - started, 2),
    }
    log(
        f"wrote {out}: {len(images)}/{len(names)} images registered, {rec.num_points3D():,} 3D points; "
        f"model and the photos' camera.json in {sfm_dir}"
    )
    return summary


def map_colmap(model_dir: Path, images_dir: Path, out: Path, conf: MapSection, log=print) -> dict:
    """Our features triangulated with the fixed poses of an existing COLMAP model."""
    import pycolmap  # pycolmap: heavy  # noqa: PLC0415

    started = time.perf_counter()
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise InputError(model_dir, "COLMAP model folder does not exist")
    try:
        reference = pycolmap.Reconstruction(str(model_dir))
    except Exception as exc:  # pycolmap raises RuntimeError/ValueError on a bad model
        raise InputError(model_dir, f"not a COLMAP sparse model (cameras, images, points3D): {exc}") from None
    names = sorted(im.name for im in reference.images.values() if im.has_pose)
    if not names:
        raise InputError(model_dir, "the model has no posed images")
    for name in names:
        require_file(Path(images_dir) / name)
    extractor = extractor_for(conf, model=True)
    feats = _extract_all(images_dir, names, extractor, log)
    index = {n: i for i, n in enumerate(names)}
    covisible: dict[tuple, int] = {}
    for point in reference.points3D.values():
        imgs = sorted(
            {
                index[reference.images[e.image_id].name]
                for e in point.track.elements
                if reference.images[e.image_id].name in index
            }
        )
        for a in range(len(imgs)):
            for b in range(a + 1, len(imgs)):
                covisible[(imgs[a], imgs[b])] = covisible.get((imgs[a], imgs[b]), 0) + 1
    pairs = {p for p, n in covisible.items() if n >= 15}
    if not pairs:
        pairs = (
            {(i, j) for i in range(len(names)) for j in range(i + 1, len(names))}
            if len(names) <= conf.exhaustive_below
            else _retrieval_pairs(names, feats, conf.sfm_pairs, conf.codebook_size)
        )
    with tempfile.TemporaryDirectory(prefix="hps_colmap_") as tmp:
        tmp = Path(tmp)
        with pycolmap.Database.open(str(tmp / "database.db")) as db:
            for camera in reference.cameras.values():
                db.write_camera(camera, use_camera_id=True)
            for rig in reference.rigs.values():
                db.write_rig(rig, use_rig_id=True)
            for frame in reference.frames.values():
                db.write_frame(frame, use_frame_id=True)
            for image in reference.images.values():
                db.write_image(image, use_image_id=True)
        n = _match_into(tmp / "database.db", tmp / "pairs.txt", names, feats, pairs, conf)
        log(f"{len(pairs)} co-visible pairs, {n:,} matches; verifying and triangulating with the model's poses")
        pycolmap.verify_matches(str(tmp / "database.db"), str(tmp / "pairs.txt"))
        (tmp / "tri").mkdir()
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = conf.threads
        options.triangulation.ignore_two_view_tracks = False
        rec = pycolmap.triangulate_points(
            reference,
            str(tmp / "database.db"),
            str(images_dir),
            str(tmp / "tri"),
            clear_points=True,
            options=options,
            refine_intrinsics=False,
        )
    images = _db_images_from_model(rec, feats, names)
    db = FeatureDatabase(
        "colmap",
        "model",
        {"name": extractor.name, **extractor.conf},
        images,
        meta={"source": str(images_dir), "model": str(model_dir)},
    )
    _finalize(db, conf, lambda name: read_rgb(Path(images_dir) / name), log)
    db.save(out)
    summary = {
        "mode": "colmap",
        "images": len(images),
        "points3d": rec.num_points3D(),
        "seconds": round(time.perf_counter() - started, 2),
    }
    log(f"wrote {out}: {len(images)} images, {rec.num_points3D():,} triangulated 3D points")
    return summary


def run_capture(capture, log=print) -> Path:
    """Scan mode from the capture's scan and ``scene/database`` (cameras.json + poses.json),
    or COLMAP mode when ``scene/database`` holds a sparse model (``sparse/0`` or ``sparse``)."""
    out = capture.output("map")
    out.parent.mkdir(parents=True, exist_ok=True)
    db_dir = capture.input("database")
    images = db_dir / "images"
    digest = capture.config.digest("map")
    if (db_dir / "poses.json").exists():
        scan = capture.input("scan")
        inputs = [scan, db_dir / "cameras.json", db_dir / "poses.json", *sorted(images.rglob("*.*"))]
        if capture.is_up_to_date(out, inputs, digest):
            log(f"{out} is up to date")
            return out
        map_scan(scan, images, db_dir / "cameras.json", db_dir / "poses.json", out, capture.config.map, log=log)
    else:
        model = next(
            (
                p
                for p in (db_dir / "sparse" / "0", db_dir / "sparse")
                if (p / "images.bin").exists() or (p / "images.txt").exists()
            ),
            None,
        )
        if model is None:
            raise InputError(db_dir, "needs cameras.json + poses.json (scan mode) or a COLMAP model in sparse/0")
        inputs = sorted(model.iterdir()) + sorted(images.rglob("*.*"))
        if capture.is_up_to_date(out, inputs, digest):
            log(f"{out} is up to date")
            return out
        map_colmap(model, images, out, capture.config.map, log=log)
    capture.mark_done(out, digest)
    return out
