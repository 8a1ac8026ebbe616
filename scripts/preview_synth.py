"""Pictures of a synthetic scene for the README: an overview render of the mesh and
one head-camera frame (GoPro-like distortion) from inside it.

    python scripts/preview_synth.py [--seed 3] [--preset demo] [--out docs]

Writes OUT/synth_scene.png and OUT/synth_headcam.png.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--out", type=Path, default=Path("docs"))
    args = parser.parse_args(argv)

    from hps_blender.render import render_pinhole_views
    from hps_core.geometry.camera import gopro_like, look_at
    from hps_core.geometry.scene_io import export_glb
    from hps_core.synth.headcam import covering_pinhole, distort, distortion_maps
    from hps_core.synth.scene.build import generate_scene

    mesh, layout = generate_scene(args.seed, args.preset)
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        glb = Path(tmp) / "mesh.glb"
        # The overview looks in from above the ceiling, which is left out of that view.
        normals_up = mesh.face_normals[:, 2] < -0.9
        heights = mesh.triangles_center[:, 2]
        open_top = mesh.copy()
        open_top.update_faces(~(normals_up & (heights > 2.0)))
        export_glb(open_top, glb)
        eye = centre + [0.35 * (hi[0] - lo[0]), -0.9 * (hi[1] - lo[1]), 1.1 * max(hi[:2] - lo[:2])]
        (overview,) = render_pinhole_views(glb, look_at(eye, centre - [0, 0, 1.0])[None], 960, 600, 1000.0)
        cv2.imwrite(str(args.out / "synth_scene.png"), cv2.cvtColor(overview, cv2.COLOR_RGB2BGR))

        export_glb(mesh, glb)
        seat = layout.seats[0]
        room = next(r for r in layout.rooms if r.id == seat.room)
        (x0, y0), (x1, y1) = room.box
        eye = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.65])
        target = np.array(seat.top_centre)
        if np.linalg.norm(target[:2] - eye[:2]) < 0.5:
            eye[:2] += 1.0
        cam = gopro_like(640, 360)
        pinhole = covering_pinhole(cam)
        (view,) = render_pinhole_views(glb, look_at(eye, target)[None], pinhole.width, pinhole.height, pinhole.f)
        frame = distort(view, distortion_maps(cam, pinhole))
        cv2.imwrite(str(args.out / "synth_headcam.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out / 'synth_scene.png'} and {args.out / 'synth_headcam.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
