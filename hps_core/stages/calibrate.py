"""``hps calibrate``: the head camera's intrinsics from checkerboard photos or a video,
written atomically as ``camera.json`` (see :mod:`hps_core.calibration.checkerboard`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hps_core.calibration.checkerboard import calibrate, options, tty_progress
from hps_core.config import CalibrateSection
from hps_core.geometry.camera import Camera


def run_calibrate(
    out: Path,
    images: Path | None = None,
    video: Path | None = None,
    board: str = CalibrateSection.board,
    square: float = CalibrateSection.square_m,
    conf: dict | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[str], None] = tty_progress,
) -> Camera:
    """:func:`calibrate`, written atomically to ``out``. The board, square size and ``conf``
    (see :func:`options`) default to the config's ``[calibrate]`` defaults."""
    camera = calibrate(images, video, board, square, conf, log, progress)
    camera.save(Path(out))
    log(f"calibrate: wrote {out}")
    return camera


def run_capture(capture, log=print) -> Path:
    """The capture form: ``sensors/calibration`` (photos or a video) -> ``work/camera.json``,
    with the ``[calibrate]`` settings (the CLI's flags are overrides of them); skipped when
    up to date."""
    c = capture.config.calibrate
    conf = options(c)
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
        board=c.board,
        square=c.square_m,
        conf=conf,
        log=log,
    )
    capture.mark_done(out, digest)
    return out
