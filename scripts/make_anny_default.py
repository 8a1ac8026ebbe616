"""Regenerate the shipped default body: Anny folded onto the 24 joints at the default
phenotype (every value 0.5).

    .venv/bin/python scripts/make_anny_default.py

Writes hps_core/body/data/anny_default.npz (about 0.5 MB), which ``load_anny`` reads
instead of building Anny. Run it after an Anny upgrade or a change to the fold
(``FOLD_VERSION``); tests/core/body/test_body_anny.py checks the shipped file against a fresh fold.
Anny's code is Apache-2.0 and its MakeHuman assets CC0, so the folded model ships freely.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hps_core.body.anny_model import DEFAULT_PHENOTYPE, SHIPPED_DEFAULT, fold_anny, make_anny  # noqa: E402


def main() -> None:
    model = fold_anny(make_anny(), dict(DEFAULT_PHENOTYPE))
    SHIPPED_DEFAULT.parent.mkdir(parents=True, exist_ok=True)
    model.save_npz(SHIPPED_DEFAULT)
    print(
        f"wrote {SHIPPED_DEFAULT}: {model.num_vertices} vertices, {len(model.faces)} faces, "
        f"{SHIPPED_DEFAULT.stat().st_size / 1e6:.2f} MB ({model.meta})"
    )


if __name__ == "__main__":
    main()
