"""The ``hps`` command line.

Exit status: 0 success, 2 bad input (one line on stderr naming the file and the
problem), 1 internal failure. ``--debug`` shows tracebacks.

Each command has its ``add_<command>`` (its subparser and flags) beside its
``_cmd_<command>`` (what it runs). A flag that sets a config value is an override
of that value: ``hps localize --top-k 10`` is ``--set localize.top_k=10``, applied
after the other ``--set`` overrides, and its help shows the config's default.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from hps_core.calibration.checkerboard import options
from hps_core.capture import Capture
from hps_core.config import CalibrateSection, Config, load_config
from hps_core.errors import InputError
from hps_core.geometry import scene_summary
from hps_core.io import bvh, mvnx
from hps_core.media import video_summary
from hps_core.stages import evaluate, fit, gt, imu, localize, sync
from hps_core.stages import mapping as map_stage
from hps_core.stages.calibrate import run_calibrate, run_capture
from hps_core.stages.render import render_video
from hps_core.synth.generate import SynthPreset, synthesize
from hps_core.synth.realism import REALISMS
from hps_core.workflows.bench import BenchOptions, run_bench
from hps_core.workflows.run import run_demo, run_pipeline

Subparsers = Any  # what ArgumentParser.add_subparsers returns (argparse keeps its class private)

# The namespace attribute that maps a config flag's dest to its "section.key".
_CONFIG_FLAGS = "config_flags"


# --- flags, config overrides and defaults ---------------------------------------------------------


def _common() -> argparse.ArgumentParser:
    """``--debug`` and ``--set`` after the subcommand too, so that
    ``hps imu CAPTURE --set imu.smooth_frames=9`` works."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", dest="sub_debug", action="store_true", help="show tracebacks on errors")
    common.add_argument(
        "--set",
        dest="sub_overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value (after capture.toml)",
    )
    return common


def _add_command(subparsers: Subparsers, name: str, **kwargs) -> argparse.ArgumentParser:
    return subparsers.add_parser(name, parents=[_common()], **kwargs)


def config_default(field: str) -> Any:
    """The config's default of ``field`` ("section.key")."""
    section, key = field.split(".")
    return getattr(Config().section(section), key)


def dataclass_default(cls: type, name: str) -> Any:
    """The default of the dataclass field ``name`` of ``cls`` (its factory's value too)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _config_flag(parser: argparse.ArgumentParser, *flags: str, field: str, help: str, **kwargs) -> None:
    """A flag that sets the config's ``field`` ("section.key"): given, its value is applied as
    ``--set field=VALUE`` would be. Its type comes from the field's annotation (a switch for a
    bool, the choices of a Literal); ``{default}`` in ``help`` is the field's default."""
    section, key = field.split(".")
    hint = typing.get_type_hints(type(Config().section(section)))[key]
    if hint is bool:
        kwargs.setdefault("action", "store_true")
    elif typing.get_origin(hint) is Literal:
        kwargs.setdefault("choices", typing.get_args(hint))
    else:
        kwargs.setdefault("type", hint)
    action = parser.add_argument(*flags, default=None, help=help.format(default=config_default(field)), **kwargs)
    fields = parser.get_default(_CONFIG_FLAGS)
    if fields is None:
        fields = {}
        parser.set_defaults(**{_CONFIG_FLAGS: fields})
    fields[action.dest] = field


def _toml(value: Any) -> str:
    """``value`` as the TOML that ``--set`` reads."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    return repr(value)  # int, or float (inf and nan included)


def flag_overrides(args: argparse.Namespace) -> list[str]:
    """``section.key=VALUE`` for each config flag given on the command line."""
    fields: dict[str, str] = getattr(args, _CONFIG_FLAGS, None) or {}
    return [
        f"{field}={_toml(getattr(args, dest))}" for dest, field in fields.items() if getattr(args, dest) is not None
    ]


def _stage_config(args: argparse.Namespace):
    """The capture (capture form) or None, and the config, for a stage command: the
    defaults, capture.toml, then ``args.overrides`` (--set, then the config flags)."""

    if args.capture is not None:
        capture = Capture.open(args.capture, args.overrides)
        return capture, capture.config
    return None, load_config(None, args.overrides)


def _require(args: argparse.Namespace, *names: str) -> None:
    missing = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is None]
    if missing:
        raise InputError(args.command, f"give a CAPTURE folder, or {' and '.join(missing)}")


# --- the commands ---------------------------------------------------------------------------------


def _inspectors() -> dict[str, tuple[Callable, Callable]]:
    """File suffix -> (summarize, format) for ``hps inspect``."""

    scene = (scene_summary.summarize_scene, scene_summary.format_summary)
    video = (video_summary.summarize_video, video_summary.format_video_summary)
    return {
        ".ply": scene,
        ".obj": scene,
        ".glb": scene,
        ".gltf": scene,
        ".mvnx": (mvnx.summarize_mvnx, mvnx.format_mvnx_summary),
        ".bvh": (bvh.summarize_bvh, bvh.format_bvh_summary),
        **dict.fromkeys(video_summary.VIDEO_SUFFIXES, video),
    }


def _cmd_inspect(args: argparse.Namespace) -> int:

    inspectors = _inspectors()
    path = Path(args.file)
    if path.suffix.lower() not in inspectors:
        raise InputError(path, f"unsupported file type {path.suffix!r} (expected {', '.join(inspectors)})")
    summarize, fmt = inspectors[path.suffix.lower()]
    summary = summarize(path)
    print(json.dumps(summary, indent=2) if args.json else fmt(summary))
    return 0


def add_inspect(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "inspect",
        help="summarise a scene (PLY, OBJ, GLB), motion (MVNX, BVH) or video file",
        description="Summarise a scene file (PLY, OBJ, GLB/GLTF): points, bounds, colours; a motion file "
        "(MVNX, BVH): format, version, rate, frames, segments or joints, and the data channels "
        "present; or a video (MP4, MOV, MKV, AVI): resolution, fps, frame count, audio.",
    )
    p.add_argument("file", help="the file to summarise")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_inspect)


def _cmd_sync(args: argparse.Namespace) -> int:

    capture, config = _stage_config(args)
    if capture is not None:
        out = sync.run_capture(capture)
    else:
        _require(args, "video", "imu", "out")
        out = Path(args.out)
        sync.run_sync(Path(args.video), Path(args.imu), out, config)
    if args.drift_report:
        sync.write_drift_report(out)
    return 0


def add_sync(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "sync",
        help="clock offset and drift between the head-camera video and the IMU, from claps",
        description="Find the claps in the video's audio and in the IMU hand accelerations, and "
        "fit imu_time = offset + scale * video_time. Writes CAPTURE/work/sync.json.",
    )
    p.add_argument("capture", nargs="?", help="capture folder (inputs and output from it)")
    p.add_argument("--video", help="head-camera video with audio (instead of a capture)")
    p.add_argument(
        "--imu",
        help="IMU recording: .mvnx, .bvh or *_pose.txt, or a hand-acceleration .npz "
        "(times_s, hand_acceleration) (instead of a capture)",
    )
    p.add_argument("--out", help="output sync.json (instead of a capture)")
    p.add_argument(
        "--drift-report",
        action="store_true",
        help="also write drift_report.json and .png beside sync.json: the drift after a sync on the "
        "first clap, at every later clap, and its rate in ms per hour (claps every few minutes)",
    )
    _config_flag(p, "--imu-frame", field="sync.imu_frame", help="the IMU frame of the clap, overriding detection")
    _config_flag(
        p, "--video-time", field="sync.video_time", help="the video time (s) of the clap, overriding detection"
    )
    p.set_defaults(func=_cmd_sync)


def _cmd_imu(args: argparse.Namespace) -> int:

    capture, config = _stage_config(args)
    if capture is not None:
        imu.run_capture(capture)
    else:
        _require(args, "input", "out")
        imu.run_imu(
            Path(args.input),
            Path(args.out),
            config,
            sync_path=Path(args.sync) if args.sync else None,
            video_path=Path(args.video) if args.video else None,
        )
    return 0


def add_imu(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "imu",
        help="IMU recording to body-model poses on the video clock, with contacts and sitting",
        description="Read an IMU recording, retarget it onto the body model, resample it to the "
        "video frames through sync.json, and label foot contacts and sitting. Writes "
        "CAPTURE/work/imu.npz.",
    )
    p.add_argument("capture", nargs="?", help="capture folder (inputs and output from it)")
    p.add_argument("--input", help="IMU recording: .mvnx, .bvh or *_pose.txt (instead of a capture)")
    p.add_argument("--out", help="output imu.npz (instead of a capture)")
    p.add_argument("--sync", help="sync.json from `hps sync` (default: the clocks start together)")
    p.add_argument("--video", help="head-camera video whose frame times are the clock (default: capture.fps)")
    p.set_defaults(func=_cmd_imu)


def _cmd_calibrate(args: argparse.Namespace) -> int:

    if args.capture is not None:
        if args.images or args.video or args.out:
            raise InputError("calibrate", "give a CAPTURE folder or --images/--video with --out, not both")
        capture, _ = _stage_config(args)
        run_capture(capture)
        return 0
    if (args.images is None) == (args.video is None) or args.out is None or not args.board or not args.square:
        raise InputError(
            "calibrate", "give a CAPTURE folder, or one of --images and --video with --board, --square and --out"
        )
    # The defaults, the --set overrides, then the flags (board and square among them).
    _, config = _stage_config(args)
    c = config.calibrate
    run_calibrate(
        Path(args.out),
        images=Path(args.images) if args.images else None,
        video=Path(args.video) if args.video else None,
        board=c.board,
        square=c.square_m,
        conf=options(c),
    )
    return 0


def add_calibrate(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "calibrate",
        help="camera intrinsics (camera.json) from checkerboard photos or a video of a board",
        description="Find a checkerboard's inner corners (sub-pixel) in a folder of photos, or in frames "
        "sampled from a video (sharp, non-repeating views that cover the image, board sizes "
        "and tilts), and solve for the intrinsics with OpenCV. Views whose reprojection error "
        "stands out are dropped and the camera solved again; every view left out is listed "
        "in camera.json with its reason.",
    )
    p.add_argument(
        "capture",
        nargs="?",
        help="capture folder: sensors/calibration -> work/camera.json, with the [calibrate] settings of capture.toml",
    )
    p.add_argument("--images", metavar="DIR", help="folder of checkerboard photos (.jpg, .png, ...)")
    p.add_argument("--video", metavar="FILE", help="video of the checkerboard")
    _config_flag(
        p, "--board", field="calibrate.board", metavar="COLSxROWS", help="inner corners of the board, e.g. 9x6"
    )
    _config_flag(p, "--square", field="calibrate.square_m", metavar="METERS", help="side of one square in metres")
    p.add_argument("--out", help="output camera.json")
    _config_flag(
        p,
        "--model",
        field="calibrate.model",
        help="OPENCV: fx, fy, cx, cy, k1, k2, p1, p2 (k3 = 0); FULL_OPENCV: k3 free too "
        "(OpenCV's 5 coefficients; k4..k6 written as 0); PINHOLE: no distortion (default {default})",
    )
    _config_flag(p, "--fix-aspect-ratio", field="calibrate.fix_aspect_ratio", help="solve with fx = fy")
    _config_flag(p, "--zero-tangent", field="calibrate.zero_tangent", help="solve with p1 = p2 = 0")
    _config_flag(
        p, "--max-views", field="calibrate.max_views", help="video: views kept for the solve (default {default})"
    )
    _config_flag(
        p,
        "--stride",
        field="calibrate.stride",
        help=f"video: look at every Nth frame (default: about {CalibrateSection.video_candidates} in all)",
    )
    _config_flag(
        p,
        "--subpix-window",
        field="calibrate.subpix_window",
        metavar="PX",
        help="half-size of the sub-pixel corner window "
        f"(default: {CalibrateSection.window_fraction} of the corner spacing, 3 to 11)",
    )
    p.set_defaults(func=_cmd_calibrate)


def _cmd_map(args: argparse.Namespace) -> int:

    capture, config = _stage_config(args)
    modes = [m for m, given in (("scan", args.scan), ("colmap", args.colmap), ("sfm", args.sfm)) if given]
    if capture is not None:
        if modes:
            raise InputError("map", "give a CAPTURE folder or one of --scan, --colmap, --sfm, not both")
        map_stage.run_capture(capture)
        return 0
    if len(modes) != 1:
        raise InputError("map", "give a CAPTURE folder, or exactly one of --scan, --colmap and --sfm")
    _require(args, "images", "out")
    images, out = Path(args.images), Path(args.out)
    if args.scan:
        _require(args, "cameras", "poses")
        map_stage.map_scan(
            Path(args.scan),
            images,
            Path(args.cameras),
            Path(args.poses),
            out,
            config.map,
            figure_dir=Path(args.figures) if args.figures else None,
        )
    elif args.colmap:
        map_stage.map_colmap(Path(args.colmap), images, out, config.map)
    else:
        map_stage.map_sfm(images, out, config.map)
    return 0


def add_map(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "map",
        help="the localization database of a scene (scan, COLMAP model or SfM)",
        description="Build the localization database (one HDF5 file): keypoints of the database photos "
        "with their 3D points, and a retrieval index. Scan mode lifts keypoints through point-index "
        "maps splatted from the scan; COLMAP mode triangulates them with an existing model's "
        "poses; SfM mode runs incremental SfM (pycolmap) when there is no scan. A capture folder "
        "uses scene/scan.ply and scene/database/ and writes CAPTURE/work/database.h5.",
    )
    p.add_argument("capture", nargs="?", help="capture folder (inputs and output from it)")
    p.add_argument("--scan", metavar="PLY", help="scan mode: the scene's coloured point cloud")
    p.add_argument("--colmap", metavar="MODEL_DIR", help="COLMAP mode: a sparse model of the photos")
    p.add_argument("--sfm", action="store_true", help="SfM mode: reconstruct the photos with pycolmap")
    p.add_argument("--images", metavar="DIR", help="the database photos")
    p.add_argument("--cameras", help="scan mode: cameras.json ({name: camera.json entry})")
    p.add_argument("--poses", help="scan mode: poses.json ({image: {camera, position, quaternion}})")
    p.add_argument("--figures", metavar="DIR", help="scan mode: write each photo beside its scan rendering here")
    p.add_argument("--out", help="output database (.h5)")
    p.set_defaults(func=_cmd_map)


def _cmd_localize(args: argparse.Namespace) -> int:

    capture, config = _stage_config(args)
    if capture is not None:
        try:
            localize.run_capture(capture)
        except localize.ChunksFailed as exc:  # what was done is kept; a rerun retries the rest
            print(f"hps: {exc}", file=sys.stderr)
            return 1
        return 0
    _require(args, "db", "camera", "out")
    summary = localize.run_localize(
        Path(args.db),
        Path(args.camera),
        Path(args.out),
        config.localize,
        video=Path(args.video) if args.video else None,
        images=Path(args.images) if args.images else None,
    )
    return 1 if summary["failed_chunks"] else 0  # what was done is kept; a rerun retries the rest


def add_localize(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "localize",
        help="camera pose of every head-camera frame against the database",
        description="Localize video frames or images against a database from `hps map`: undistort, "
        "extract features, retrieve the top-K database images, match, and solve the absolute "
        "pose with LO-RANSAC (pycolmap). Writes localization.json ({frame: pose or null}, "
        "camera-to-world) and localization_stats.json; a rerun skips frames already done.",
    )
    p.add_argument("capture", nargs="?", help="capture folder (work/database.h5, work/camera.json, the video)")
    p.add_argument("--db", help="database from `hps map` (instead of a capture)")
    p.add_argument("--camera", help="calibrated head camera, camera.json (instead of a capture)")
    p.add_argument("--video", help="head-camera video")
    p.add_argument("--images", metavar="DIR", help="query images (keys are the file stems)")
    p.add_argument("--out", help="output localization.json")
    _config_flag(p, "--every", field="localize.every", help="localize every Nth frame")
    _config_flag(p, "--first", field="localize.first", help="first frame")
    _config_flag(p, "--last", field="localize.last", help="last frame (inclusive)")
    _config_flag(p, "--workers", field="localize.workers", help="parallel processes (default {default})")
    _config_flag(
        p,
        "--ray",
        field="localize.ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="localize on Ray: alone, a Ray of this machine's CPUs; auto, HOST:PORT or ray://HOST:PORT, "
        "a running cluster (every node must see the capture at the same path)",
    )
    _config_flag(p, "--top-k", field="localize.top_k", help="database images retrieved per frame (default {default})")
    _config_flag(
        p, "--max-side", field="localize.max_side", help="longer side frames are shrunk to (default {default})"
    )
    _config_flag(p, "--min-inliers", field="localize.min_inliers", help="PnP inliers needed to accept a pose")
    p.set_defaults(func=_cmd_localize)


def _cmd_fit(args: argparse.Namespace) -> int:

    capture, _ = _stage_config(args)
    fit.run_capture(capture)
    return 0


def add_fit(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "fit",
        help="the joint optimization: IMU, camera and scene into one body motion (result.npz)",
        description="Filter the localizations against the IMU (Algorithm 1), align the IMU to the scene and "
        "find the camera's mount on the head, then fit windows of frames with Adam: "
        "self-localization, scene contacts and sliding, the IMU pose prior and smoothness, and "
        "(modified) interpenetration. Checkpoints each window in CAPTURE/work/fit/ALGORITHM/; "
        "a rerun resumes. Writes CAPTURE/work/result.npz and result.json.",
    )
    p.add_argument("capture", help="capture folder (work/imu.npz, work/localization.json, scene/scan.ply)")
    _config_flag(
        p,
        "--algorithm",
        field="fit.algorithm",
        help="main: the paper's energies; modified: the supplementary's, with interpenetration "
        "(default: fit.algorithm, {default})",
    )
    _config_flag(p, "--steps", field="fit.steps", help="Adam steps per window (default {default})")
    p.set_defaults(func=_cmd_fit)


def _cmd_evaluate(args: argparse.Namespace) -> int:

    capture, _ = _stage_config(args)
    out = evaluate.run_capture(capture)
    md = out.with_suffix(".md")
    if md.exists():
        print(md.read_text())
    return 0


def add_evaluate(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "evaluate",
        help="errors against ground truth: IMU-only, camera-only, HPS main and modified",
        description="Compare each method with gt/: root error, MPJPE, head-camera pose error, foot skating, "
        "penetration into the scene, jitter. Writes CAPTURE/work/metrics.json, metrics.md and "
        "metrics.png (top view of the trajectories, error over time).",
    )
    p.add_argument("capture", help="capture folder with gt/")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_run(args: argparse.Namespace) -> int:

    capture, _ = _stage_config(args)
    report = run_pipeline(capture)
    print(json.dumps(report, indent=2))
    return 0


def add_run(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "run",
        help="every stage of a capture in order, skipping the ones that are up to date",
        description="calibrate, map, localize, sync, imu, fit and evaluate, each skipped when its output is "
        "up to date, so a rerun resumes after a crash. Without a head-camera video the capture "
        "must bring work/localization.json.",
    )
    p.add_argument("capture", help="capture folder")
    p.set_defaults(func=_cmd_run)


def _cmd_gt(args: argparse.Namespace) -> int:

    capture, _ = _stage_config(args)
    corrections = Path(args.corrections) if getattr(args, "corrections", None) else None
    if args.gt_command == "register":
        gt.run_register(capture, corrections)
    elif args.gt_command == "cloud":
        gt.run_cloud(capture)
    else:
        out = gt.run_all(capture, corrections) if args.gt_command == "all" else gt.run_chamfer(capture)
        print(gt.markdown_table(json.loads(out.read_text()), title=capture.root.name))
    return 0


def add_gt(subparsers: Subparsers) -> None:
    p = subparsers.add_parser(
        "gt",
        help="RGB-D ground truth: register depth cameras, extract body clouds, Chamfer scores",
        description="Ground truth from static RGB-D cameras (sensors/rgbd/: rig.json, depth PNGs, an "
        "empty-scene recording). register: each camera's pose in the scan (localizer on "
        "the empty-scene colour frame, point-to-plane ICP, corrections, final ICP); "
        "cloud: the body's points per frame (background subtraction, DBSCAN); chamfer: "
        "the Chamfer distance of every method's body to those points. Outputs in "
        "CAPTURE/work/rgbd/; each step is skipped when up to date.",
    )
    gt_sub = p.add_subparsers(dest="gt_command", metavar="STEP", required=True)
    steps = {
        "register": "depth-camera poses in the scan -> work/rgbd/registration.json (needs `hps map` first)",
        "cloud": "the body's RGB-D points per depth frame -> work/rgbd/clouds.npz",
        "chamfer": "Chamfer distance of each method's body (and the ground truth's) -> work/rgbd/chamfer.json",
        "all": "register, cloud and chamfer in order",
    }
    for step, text in steps.items():
        q = _add_command(gt_sub, step, help=text, description=text)
        q.add_argument("capture", help="capture folder with sensors/rgbd/")
        if step in ("register", "all"):
            q.add_argument(
                "--corrections",
                metavar="FILE",
                help="per-camera corrections after the first ICP: {cam: {translation_m: [x, y, z], "
                "rotation_deg: [rx, ry, rz]}} (world axes, about the camera centre) or {cam: "
                "{depth_to_world: 4x4}} to start a camera by hand (default: "
                "sensors/rgbd/corrections.json when present)",
            )
        q.set_defaults(func=_cmd_gt)


def _cmd_demo(args: argparse.Namespace) -> int:

    out = Path(args.out)
    report = run_demo(out, seed=args.seed, overrides=args.overrides)
    print(json.dumps(report, indent=2))
    print(f"\noutputs in {out / 'work'}:")
    for name in (
        "result.npz",
        "result.json",
        "metrics.json",
        "metrics.md",
        "metrics.png",
        "render_fit.mp4",
        "localization.json",
    ):
        if (out / "work" / name).exists():
            print(f"  {out / 'work' / name}")
    return 0


def add_demo(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "demo",
        help="the synthetic demo end to end: hps synth --preset demo, then hps run",
        description="Write the synthetic demo capture (30 s of video; once) and run every stage on it, then "
        "render the fit's video: about 13 minutes on 2 cores. Prints where the outputs are and the "
        "seconds of every step; a rerun resumes where it stopped.",
    )
    p.add_argument("--out", default="demo_out", help="the demo capture folder (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_demo)


def _cmd_render(args: argparse.Namespace) -> int:

    render_video(
        args.capture,
        Path(args.out) if args.out else None,
        source=args.source,
        width=args.width,
        height=args.height,
        engine=args.engine,
        split=args.split,
        audio=not args.no_audio,
        first=args.first,
        last=args.last,
        log=lambda line: print(line, flush=True),
        overrides=args.overrides,
    )
    return 0


def add_render(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "render",
        help="render a result video (MP4) with Blender: follow camera, optional split screen",
        description="Render a capture's motion with Blender (the bpy module): the scene mesh (or the scan as "
        "coloured splats), the body and a third-person camera that follows it; --split puts the "
        "real head-camera frame (undistorted) and the scene seen from the estimated head camera "
        "beside it. H.264 MP4 with the head-camera video's sound. Workbench by default.",
    )
    p.add_argument("capture", help="capture folder (the motion of --source, scene/, sensors/)")
    p.add_argument("--out", help="output .mp4 (default CAPTURE/work/render_SOURCE.mp4)")
    p.add_argument(
        "--source",
        choices=("fit", "imu_only", "camera_only", "gt"),
        default="fit",
        help="fit: work/result.npz (default); imu_only / camera_only: the baselines in "
        "work/init.npz; gt: the ground truth gt/motion.npz",
    )
    p.add_argument("--width", type=int, default=640, help="width of each view in pixels (default %(default)s)")
    p.add_argument("--height", type=int, default=360, help="height in pixels (default %(default)s)")
    p.add_argument(
        "--engine",
        choices=("workbench", "eevee", "cycles"),
        default="workbench",
        help="workbench: fast, no GPU (default); eevee; cycles: path traced, about 1 s a frame on a CPU",
    )
    p.add_argument(
        "--split",
        action="store_true",
        help="three views: follow camera | real head-camera frame | scene from the estimated camera",
    )
    p.add_argument("--no-audio", action="store_true", help="leave out the head-camera video's sound")
    p.add_argument("--first", type=int, default=0, help="first video frame (default %(default)s)")
    p.add_argument("--last", type=int, default=-1, help="last video frame, inclusive (default %(default)s: the last)")
    p.set_defaults(func=_cmd_render)


def _cmd_synth(args: argparse.Namespace) -> int:

    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.force:
        raise InputError(out, "output folder is not empty (pass --force to write into it)")
    timings = synthesize(
        out,
        preset=args.preset,
        seed=args.seed,
        scan_spacing=args.scan_spacing,
        drift_ms_per_hour=args.drift_ms_per_hour,
        kinects=args.kinects,
        realism=args.realism,
    )
    print("done: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return 0


def add_synth(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "synth",
        help="write a synthetic capture with ground truth (scene, photos, IMU, video)",
        description="Write a complete synthetic capture: procedural scene and scan, database photos, "
        "ground-truth motion, an Xsens MVNX recording with realistic errors, the head-camera "
        "video with the clap, calibration photos, and gt/. Deterministic for a given seed.",
    )
    p.add_argument("--preset", choices=("tiny", "demo", "bench"), default="tiny")
    p.add_argument(
        "--realism",
        choices=REALISMS,
        default="clean",
        help="clean: today's sharp, evenly lit world (default); hard: blank and repeated walls, motion blur, "
        "auto-exposure, noise and compression, Xsens-sized drift and stream defects, crystal drift, a suit that "
        "starts and stops apart from the video; what it made goes to gt/realism.json",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the capture folder to write")
    p.add_argument("--force", action="store_true", help="write into a folder that is not empty")
    p.add_argument("--scan-spacing", type=float, help="point spacing of scene/scan.ply in metres, 0.005 to 0.02")
    p.add_argument(
        "--drift-ms-per-hour",
        type=float,
        help=f"clock drift of the IMU against the video (default {dataclass_default(SynthPreset, 'drift_ms_per_hour'):g})",
    )
    p.add_argument(
        "--kinects",
        action="store_true",
        help="add three synthetic Azure Kinects around the subject (sensors/rgbd/, gt/rgbd.json) for `hps gt`",
    )
    p.set_defaults(func=_cmd_synth)


def _cmd_bench(args: argparse.Namespace) -> int:

    out = Path(args.out)
    opts = BenchOptions(
        out=out,
        root=Path(args.root) if args.root else out / "captures",
        preset=args.preset,
        realism=args.realism,
        seeds=args.seeds,
        steps=args.steps,
        localize_every=args.localize_every,
        localize_width=args.localize_width,
        rgbd=not args.no_rgbd,
        kinect_seconds=args.kinect_seconds,
        rerun=args.rerun,
        overrides=list(args.overrides),
        ray=args.ray or "",
        ray_cpus=args.ray_cpus,
    )
    run_bench(opts, log=lambda *a: print(*a, flush=True))
    return 0


def add_bench(subparsers: Subparsers) -> None:
    p = _add_command(
        subparsers,
        "bench",
        help="the benchmark report: accuracy, localization, fit speed and RGB-D Chamfer over seeds",
        description="Run synthetic captures over several seeds (made once under --root and reused) through "
        "the localizer, both fits, the evaluation and the RGB-D ground truth, and write "
        "OUT/index.md with its plots. A seed's figures are kept in its capture's work/bench.json; "
        "an interrupted run resumes at the seed it stopped in.",
    )

    def default(name: str) -> Any:
        return dataclass_default(BenchOptions, name)

    p.add_argument("--out", required=True, help="the report folder (index.md, summary.json, summary.md, PNGs)")
    p.add_argument("--root", help="where the captures are made and kept (default: OUT/captures)")
    p.add_argument(
        "--preset",
        choices=("tiny", "demo", "bench"),
        default=default("preset"),
        help="the synthetic preset (default %(default)s: 3 minutes, 5,400 frames)",
    )
    p.add_argument(
        "--realism",
        choices=REALISMS,
        default=default("realism"),
        help="the synthetic world (default %(default)s; see hps synth --help)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=default("seeds"),
        help=f"one capture per seed (default {' '.join(map(str, default('seeds')))})",
    )
    p.add_argument("--steps", type=int, help="Adam steps per fit window (default: the config's)")
    p.add_argument(
        "--localize-every",
        type=int,
        default=default("localize_every"),
        help="localize every Nth frame of the true head-camera path (default %(default)s)",
    )
    p.add_argument(
        "--localize-width",
        type=int,
        default=default("localize_width"),
        help="width of those rendered frames (default %(default)s)",
    )
    p.add_argument(
        "--kinect-seconds",
        type=float,
        default=default("kinect_seconds"),
        help="seconds of RGB-D per capture (default %(default)g)",
    )
    p.add_argument("--no-rgbd", action="store_true", help="leave out the Kinects and the Chamfer metric")
    p.add_argument("--rerun", action="store_true", help="measure every seed again instead of reusing kept figures")
    p.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="one Ray task per seed: alone, a Ray of this machine's CPUs; auto, HOST:PORT or ray://HOST:PORT, "
        "a running cluster (every node must see --root at the same path)",
    )
    p.add_argument(
        "--ray-cpus", type=int, default=default("ray_cpus"), help="with --ray: CPUs per seed (default %(default)s)"
    )
    p.set_defaults(func=_cmd_bench)


# --- the parser and main --------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hps",
        description="HPS: full-body pose and location in a pre-scanned scene from body-worn IMUs and a head camera.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value (after capture.toml), e.g. --set body.model=smpl",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in (
        add_inspect,
        add_sync,
        add_imu,
        add_calibrate,
        add_map,
        add_localize,
        add_fit,
        add_evaluate,
        add_run,
        add_gt,
        add_demo,
        add_render,
        add_synth,
        add_bench,
    ):
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.debug = args.debug or args.sub_debug
    # --set before and after the subcommand, then the flags that set config values.
    args.overrides = args.overrides + args.sub_overrides + flag_overrides(args)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except InputError as exc:
        if args.debug:
            raise
        print(f"hps: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hps: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an internal failure: a bug, not the user's input
        if args.debug:
            raise
        print(
            f"hps: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)", file=sys.stderr
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
