"""Regenerate the shipped Anny contact vertex sets from their geometric rule.

    python scripts/make_anny_vertex_sets.py

Writes hps_core/body/vertex_sets/anny.json. Run it after an Anny upgrade that
changes the mesh; tests/core/body/test_body_anny.py checks the sets geometrically.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hps_core.body.anny_model import DEFAULT_PHENOTYPE, fold_anny, make_anny  # noqa: E402
from hps_core.body.vertex_sets import SHIPPED_DIR, derive_contact_sets, save_vertex_sets  # noqa: E402


def main() -> None:
    model = fold_anny(make_anny(), dict(DEFAULT_PHENOTYPE))
    sets = derive_contact_sets(model)
    out = SHIPPED_DIR / "anny.json"
    save_vertex_sets(out, sets, "anny", model.num_vertices)
    print(f"wrote {out}: " + ", ".join(f"{k} {len(v)}" for k, v in sets.items()))


if __name__ == "__main__":
    main()
