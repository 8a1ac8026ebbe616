"""The demo: the body model posed in a scene, written to a PLY and rendered.

    python scripts/demo.py --out demo_out [--set body.model=capsule] [--no-render]

Writes OUT/demo_scene.ply (scene and bodies, with vertex colours) and
OUT/demo.png (a Workbench render through the bpy module).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--no-render", action="store_true", help="write the PLY only")
    args = parser.parse_args(argv)

    from hps_core.atomic import atomic_path
    from hps_core.body import load_body_model
    from hps_core.config import load_config
    from hps_core.errors import InputError
    from hps_core.synth.demo_scene import build_demo_scene, merged

    try:
        config = load_config(None, args.overrides)
        t0 = time.perf_counter()
        print(
            f"[1/3] loading body model {config.body.model!r} (the first Anny build takes a minute or two)", flush=True
        )
        model = load_body_model(config.body)
        print(f"      {model.num_vertices} vertices in {time.perf_counter() - t0:.1f} s", flush=True)
        meshes, report = build_demo_scene(model)
        ply = args.out / "demo_scene.ply"
        print(f"[2/3] writing {ply}", flush=True)
        with atomic_path(ply) as tmp:
            merged(meshes).export(tmp, file_type="ply")
        if not args.no_render:
            from hps_blender.render import MeshSpec, render_still

            png = args.out / "demo.png"
            print(f"[3/3] rendering {png} with Blender Workbench", flush=True)
            render_still(
                [MeshSpec(m.name, m.vertices, m.faces, m.colors) for m in meshes],
                eye=(2.4, -4.2, 1.9),
                target=(0.8, 0.1, 0.55),
                out_path=png,
            )
        print(json.dumps(report, indent=2))
    except InputError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
