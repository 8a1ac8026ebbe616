"""Regenerate the shipped walk clip from the CMU recording.

    .venv/bin/python scripts/make_walk_clip.py [PATH/TO/walk.bvh]

The BVH is the CMU Graphics Lab walk (mocap.cs.cmu.edu, in the cgspeed BVH conversion);
by default the copy in the tests' real-data folder (``REAL_DATA`` in tests/helpers). Writes
hps_core/synth/data/cmu_walk.npz, which synthetic captures are built from;
tests/core/synth/test_walk_clip.py rebuilds it from the same recording and checks that the
two agree.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hps_core.synth.walk_clip import SHIPPED_WALK, write_clip  # noqa: E402


def main() -> None:
    bvh = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "real" / "cmu_bvh" / "walk.bvh"
    out = write_clip(bvh, SHIPPED_WALK)
    print(f"wrote {out} from {bvh}: {out.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
