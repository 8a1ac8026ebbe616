"""The README's picture of the contact vertex sets: the body from behind and below, each set
in its colour (the colours of the Blender extension's contact markers).

    python scripts/figure_contact_sets.py [--out docs/contact_sets.png] [--vertex-sets FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/contact_sets.png"))
    parser.add_argument("--vertex-sets", help="a vertex-set JSON (default: the shipped Anny sets)")
    args = parser.parse_args()

    from hps_blender.animation import SET_COLOURS
    from hps_blender.render import MeshSpec, render_still
    from hps_core.body import load_body_model
    from hps_core.body.skeleton import VERTEX_SET_NAMES
    from hps_core.config import BodySection

    model = load_body_model(BodySection(vertex_sets=args.vertex_sets or ""))
    colours = np.full((model.num_vertices, 3), 0.78)
    for name, rgb in zip(VERTEX_SET_NAMES, SET_COLOURS):
        colours[model.vertex_sets[name]] = rgb
    import tempfile

    import cv2

    v = model.rest_vertices - [0.0, 0.0, model.rest_vertices[:, 2].min()]
    mesh = [MeshSpec("body", v, model.faces, colours)]
    views = {
        "behind": dict(eye=(0.7, 2.0, 1.0), target=(0.0, 0.0, 0.8), lens_mm=40.0),
        "soles": dict(eye=(0.0, 0.35, -1.1), target=(0.0, -0.02, 0.05), lens_mm=45.0),
    }
    images = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, view in views.items():
            path = render_still(mesh, out_path=Path(tmp) / f"{name}.png", width=480, height=480, **view)
            rgba = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32)
            if rgba.shape[2] == 4:  # onto white
                alpha = rgba[:, :, 3:] / 255.0
                rgba = rgba[:, :, :3] * alpha + 255.0 * (1.0 - alpha)
            images.append(rgba.astype(np.uint8))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), np.hstack(images))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
