"""Database photos beside the scan splatted from the same cameras (as Figure 1 of the HPS
paper), as one PNG: one row per camera of the rig (perspective front, fisheye sides),
photo on the left, rendering on the right.

    python scripts/figure_splat.py CAPTURE --out docs/splat_side_by_side.png [--station 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    for colour, thick in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, thick, cv2.LINE_AA)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/splat_side_by_side.png"))
    ap.add_argument("--station", type=int, default=1, help="which scanner station's photos")
    ap.add_argument("--point-size", type=float, help="splat width in metres (default: 1.5 x the scan's spacing)")
    ap.add_argument("--colors", type=int, default=192, help="palette size of the PNG (0: full colour)")
    args = ap.parse_args(argv)

    from PIL import Image

    from hps_core.atomic import atomic_path
    from hps_core.geometry.scene_io import load_scene
    from hps_core.geometry.splat import estimate_spacing, render_splats
    from hps_core.synth.database import load_database_poses

    db = args.capture / "scene" / "database"
    cameras, poses = load_database_poses(db)
    scan = load_scene(args.capture / "scene" / "scan.ply")
    points = np.asarray(scan.vertices, dtype=np.float32)
    colors = np.ascontiguousarray(np.asarray(scan.colors)[:, :3], dtype=np.uint8)
    size = args.point_size or 1.5 * estimate_spacing(points)
    names = sorted(n for n in poses if n.endswith(f"_{args.station:04d}.jpg"))
    if not names:
        raise SystemExit(f"no database photos of station {args.station} in {db / 'poses.json'}")
    rows = []
    for name in sorted(names, key=lambda n: (not n.startswith("front"), n)):
        camera_name, cam_to_world = poses[name]
        camera = cameras[camera_name]
        photo = cv2.cvtColor(cv2.imread(str(db / "images" / name)), cv2.COLOR_BGR2RGB)
        rgb = render_splats(points, colors, camera, cam_to_world, point_size=size).rgb
        gap = np.full((photo.shape[0], 4, 3), 255, np.uint8)
        rows.append(np.concatenate([label(photo, f"photo, {camera.model}"), gap, label(rgb, "scan splatted")], axis=1))
        print(f"{name}: {camera.model} {camera.width} x {camera.height}")
    width = max(r.shape[1] for r in rows)
    gap = np.full((4, width, 3), 255, np.uint8)
    parts = []
    for r in rows:
        side = width - r.shape[1]
        parts += [np.pad(r, ((0, 0), (side // 2, side - side // 2), (0, 0)), constant_values=255), gap]
    figure = Image.fromarray(np.concatenate(parts[:-1], axis=0))
    if args.colors:
        figure = figure.quantize(args.colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    with atomic_path(args.out) as tmp:
        figure.save(tmp, format="PNG", optimize=True)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KB), splats of {size * 100:.2f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
