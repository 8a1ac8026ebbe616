"""``hps render``: a capture's motion as an MP4 (follow view, or the split screen with the
real head-camera frames), drawn by the installed renderer
(:mod:`hps_core.render.renderer`; Blender's Workbench by default)."""

from __future__ import annotations

import os
from pathlib import Path

from hps_core.outputs import render_output
from hps_core.render.renderer import Renderer, find_renderer


def render_video(
    capture_dir: str | os.PathLike,
    out_mp4: str | os.PathLike | None = None,
    source: str = "fit",
    renderer: Renderer | None = None,
    **options,
) -> Path:
    """The ``source`` motion of ``capture_dir`` rendered to ``out_mp4`` (default
    ``work/render_<source>.mp4``); ``options`` as :meth:`Renderer.capture_video` takes them."""
    renderer = renderer or find_renderer()
    out = Path(out_mp4) if out_mp4 else render_output(capture_dir, source)
    return renderer.capture_video(capture_dir, out, source=source, **options)
