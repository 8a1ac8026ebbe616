"""``hps calibrate``: the head camera's intrinsics from checkerboard photos or a video,
written atomically as ``camera.json`` (see :mod:`hps_core.calibration.checkerboard`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hps_core.calibration.checkerboard import calibrate, options, tty_progress
from hps_core.geometry.camera import Camera


def run_calibrate(
    out: Path,
    images: Path | None = None,
    video: Path | None = None,
    board: str = "9x6",
    square: float = 0.025,
    conf: dict | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[str], None] = tty_progress,
) -> Camera:
    """:func:`calibrate`, written atomically to ``out``."""
    camera = calibrate(images, video, board, square, conf, log, progress)
    camera.save(Path(out))
    log(f"calibrate: wrote {out}")
    return camera


def run_capture(capture, board: str | None = None, square: float | None = None, log=print) -> Path:
    """The capture form: ``sensors/calibration`` (photos or a video) -> ``work/camera.json``,
    with the ``[calibrate]`` settings; skipped when up to date."""
    c = capture.config.calibrate
    conf = options(
        model=c.model, fix_aspect_ratio=c.fix_aspect_ratio, zero_tangent=c.zero_tangent, max_views=c.max_views
    )
    source = capture.input("calibration")
    out = capture.output("calibrate")
    digest = capture.config.digest("calibrate")
    inputs = sorted(source.rglob("*.*")) if source.is_dir() else [source]
    if capture.is_up_to_date(out, inputs, digest):
        log(f"{out} is up to date")
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    is_video = source.is_file()
    run_calibrate(
        out,
        images=None if is_video else source,
        video=source if is_video else None,
        board=board or c.board,
        square=square or c.square_m,
        conf=conf,
    )
    capture.mark_done(out, digest)
    return out
