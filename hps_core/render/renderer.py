"""The one seam between the core and a renderer.

The core says what to draw (a scene file and camera poses; a capture's result video)
and never names the renderer that draws it. A renderer is any object with the two
methods of :class:`Renderer`, registered as an entry point of the group
``hps.renderers`` (``pyproject.toml``); :func:`find_renderer` loads it. Ours is
the Blender add-on's ``BlenderRenderer`` (Workbench, in the bpy module).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from importlib import metadata
from pathlib import Path
from typing import Protocol

import numpy as np

from hps_core.errors import InputError

ENTRY_POINT_GROUP = "hps.renderers"
DEFAULT_RENDERER = "blender"


class Renderer(Protocol):
    def pinhole_views(
        self,
        scene_file: str | Path,
        cam_to_world: np.ndarray,
        width: int,
        height: int,
        focal_px: float,
        shading: str = "TEXTURE",
        light: str = "STUDIO",
        clip: tuple[float, float] = (0.02, 200.0),
        antialias: str = "5",
        log_path: str | Path | None = None,
    ) -> Iterator[np.ndarray]:
        """(H, W, 3) uint8 RGB views of ``scene_file`` from each (4, 4) camera-to-world pose
        of ``cam_to_world`` (N, 4, 4, OpenCV camera axes) through a centred pinhole of
        ``focal_px`` pixels. ``shading``/``light``: textured or flat, studio-lit or the
        textures' own colours. ``antialias``: the anti-aliasing samples (or FXAA, OFF).
        The renderer's own output goes to the ``log_path`` file."""
        ...

    def capture_video(
        self,
        capture_dir: str | os.PathLike,
        out_mp4: str | os.PathLike | None = None,
        source: str = "fit",
        width: int = 640,
        height: int = 360,
        engine: str = "BLENDER_WORKBENCH",
        split: bool = False,
        audio: bool = True,
        first: int = 0,
        last: int = -1,
        log=print,
        progress_every: int = 50,
        overrides: Sequence[str] = (),
    ) -> Path:
        """The ``source`` motion of a capture as an H.264 MP4 (``hps render``), written
        atomically; an InputError, with nothing written, on bad input."""
        ...


def available_renderers() -> dict[str, metadata.EntryPoint]:
    """The installed renderers by name."""
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def find_renderer(name: str | None = None) -> Renderer:
    """The renderer registered as ``name`` (default: ``$HPS_RENDERER``, else ``blender``);
    an InputError (exit 2) that says how to install one when it is missing."""
    name = name or os.environ.get("HPS_RENDERER") or DEFAULT_RENDERER
    found = available_renderers()
    if name not in found:
        have = ", ".join(sorted(found)) or "none"
        raise InputError(
            "renderer",
            f"no renderer {name!r} is installed (entry points {ENTRY_POINT_GROUP!r}: "
            f"{have}); `make install` installs the Blender one (the add-on package, with bpy)",
        )
    try:
        factory = found[name].load()
    except ImportError as exc:
        raise InputError("renderer", f"the {name!r} renderer does not load: {exc}") from None
    return factory()
