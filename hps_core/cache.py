"""Where rebuildable caches live: ``$HPS_CACHE_DIR``, default ``~/.cache/hps``."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(*parts: str) -> Path:
    root = Path(os.environ.get("HPS_CACHE_DIR", Path.home() / ".cache" / "hps"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
