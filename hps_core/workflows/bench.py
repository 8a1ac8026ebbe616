"""``hps bench --out report/``: the benchmark report over synthetic captures.

For each seed, one synthetic capture (``--preset``, default ``bench``: 3 minutes, 5,400
frames, a multi-room scene) under ``--root``. Captures are kept and reused: making one
takes minutes. What a capture lacks is made, what it has is reused:

1. **capture**: ``hps synth`` without renders, then the database photos
   (:func:`hps_core.synth.database.write_database`) and, for the RGB-D part, three virtual
   Kinects (:func:`hps_core.synth.kinect.write_kinects`).
2. **map**: ``hps map`` in scan mode (``work/database.h5``).
3. **localization**: every ``--localize-every``-th frame of the true head-camera path,
   rendered at ``--localize-width`` pixels through the GoPro-like lens
   (:func:`hps_core.synth.queries.headcam_queries`), localized with the capture's
   ``[localize]`` settings: the share localized, the share wrong (more than 0.5 m or 5°
   off), the median errors, and frames per second with the split per stage.
4. **fit**: the fit needs a localization of every frame; the bench preset has no video, so it
   uses the true clock mapping and a simulated localization
   (:mod:`hps_core.synth.localization`; clean: 1 cm and 0.5° of noise, 10 % of frames
   missing in runs, 3 % wrong; hard, the default ``--realism``: centimetres of noise and a
   drifting bias, blank-wall gaps, wrong bursts on false places and a texture-poor zone).
   ``hps imu``, then both algorithms fitted from scratch and timed, the time of one Adam
   step on a 100-frame window, and ``hps evaluate``: the accuracy of IMU-only, camera-only,
   HPS main and HPS modified.
5. **RGB-D**: ``hps gt register``, ``cloud`` and ``chamfer``: each camera's registration
   error against the true pose, the cloud extraction's speed, and the Chamfer distance
   between the ground-truth clouds and every method's body.

A seed's figures are kept in ``<capture>/work/bench.json`` and reused by later runs (so an
interrupted run resumes at the seed it stopped in); ``--rerun`` measures again.

Writes ``report/index.md`` (last), ``report/summary.json``, ``report/summary.md`` (the
summary table the README embeds) and the plots ``accuracy.png``, ``localization.png``,
``fit_speed.png`` and ``rgbd.png``.
"""

from __future__ import annotations

import io
import json
import os
import platform
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.capture import Capture
from hps_core.errors import InputError
from hps_core.geometry.pose_error import pose_errors
from hps_core.stages import evaluate, fit, gt, imu
from hps_core.stages import mapping as map_stage
from hps_core.stages.localize import run_localize, stats_path
from hps_core.synth.database import write_database
from hps_core.synth.generate import PRESETS, synthesize
from hps_core.synth.kinect import write_kinects
from hps_core.synth.localization import simulate_capture_localization
from hps_core.synth.queries import frame_errors, headcam_queries, localization_errors
from hps_core.synth.realism import REALISMS
from hps_core.synth.scene.layout import SceneLayout

METHODS = ("imu_only", "camera_only", "hps_main", "hps_modified")
LABELS = {
    "imu_only": "IMU-only",
    "camera_only": "camera-only",
    "hps_main": "HPS main",
    "hps_modified": "HPS modified",
    "gt": "ground-truth motion",
}
# metric key -> (column title, scale from metrics.json's unit to the report's)
COLUMNS = {
    "root_error_m": ("root error (cm)", 100.0),
    "mpjpe_mm": ("MPJPE (mm)", 1.0),
    "head_pos_error_m": ("head cam. (cm)", 100.0),
    "head_rot_error_deg": ("head cam. (°)", 1.0),
    "foot_skate_m": ("foot skate (cm/frame)", 100.0),
    "penetration_m": ("penetration (cm)", 100.0),
    "jitter": ("jitter (m/s³)", 1.0),
}
BENCH_FILE = "bench.json"
BENCH_VERSION = 1


@dataclass
class BenchOptions:
    out: Path
    root: Path
    preset: str = "bench"
    realism: str = "hard"  # the world of hps_core.synth.realism: "clean" or "hard"
    seeds: list[int] = field(default_factory=lambda: [0, 1])
    steps: int | None = None  # Adam steps per window; None: the config's
    localize_every: int = 30
    localize_width: int = 640
    rgbd: bool = True
    kinect_seconds: float = 1.0
    rerun: bool = False
    overrides: list[str] = field(default_factory=list)
    ray: str = ""  # "": the seeds one after another here; else one Ray task per seed (hps_core.cluster)
    ray_cpus: int = 2  # CPUs reserved for each seed's task

    def check(self) -> None:

        if self.preset not in PRESETS:
            raise InputError("--preset", f"unknown preset {self.preset!r} (known: {', '.join(PRESETS)})")
        if self.realism not in REALISMS:
            raise InputError("--realism", f"unknown realism {self.realism!r} (known: {', '.join(REALISMS)})")
        if not self.seeds or any(s < 0 for s in self.seeds) or len(set(self.seeds)) != len(self.seeds):
            raise InputError("--seeds", f"need distinct seeds >= 0, got {self.seeds}")
        if self.localize_every < 1:
            raise InputError("--localize-every", f"must be at least 1, got {self.localize_every}")
        if not 160 <= self.localize_width <= 4096:
            raise InputError("--localize-width", f"{self.localize_width} px is outside 160 to 4096")
        if self.steps is not None and self.steps < 1:
            raise InputError("--steps", f"must be at least 1, got {self.steps}")
        if not 0.1 <= self.kinect_seconds <= 60.0:
            raise InputError("--kinect-seconds", f"{self.kinect_seconds} s is outside 0.1 to 60")
        if self.out.exists() and not self.out.is_dir():
            raise InputError(self.out, "exists and is not a folder")

    @property
    def fit_overrides(self) -> list[str]:
        return list(self.overrides) + ([f"fit.steps={self.steps}"] if self.steps else [])

    def settings(self) -> dict:
        """What a seed's figures depend on: a kept bench.json with other settings is stale."""
        return {
            "version": BENCH_VERSION,
            "preset": self.preset,
            "realism": self.realism,
            "overrides": self.fit_overrides,
            "localize_every": self.localize_every,
            "localize_width": self.localize_width,
            "rgbd": self.rgbd,
            "kinect_seconds": self.kinect_seconds,
        }


# --------------------------------------------------------------------------- one capture


def capture_name(preset: str, realism: str, seed: int) -> str:
    """The folder of a kept capture: ``bench_0`` (clean) or ``bench_hard_0``."""
    return f"{preset}_{seed}" if realism == "clean" else f"{preset}_{realism}_{seed}"


def prepare_capture(cap: Path, opts: BenchOptions, seed: int, log=print) -> None:
    """Make what the capture lacks: the synthetic capture, its database photos, its Kinects."""

    quiet = lambda *_: None  # noqa: E731
    if not (cap / "gt" / "seeds.json").exists():
        log(f"  synthesizing {cap} ({opts.preset}, {opts.realism}, seed {seed}, no renders)")
        synthesize(cap, preset=opts.preset, seed=seed, render=False, log=quiet, realism=opts.realism)
    if not (cap / "scene" / "database" / "poses.json").exists():
        log("  rendering the database photos")
        p = PRESETS[opts.preset]
        seeds = json.loads((cap / "gt" / "seeds.json").read_text())
        layout = SceneLayout.from_json((cap / "gt" / "scene.json").read_text())
        write_database(
            cap,
            cap / "scene" / "mesh.glb",
            layout,
            seed=seeds["database"],
            width=p.database_width,
            max_stations=p.database_stations,
            log=quiet,
        )
    if opts.rgbd and not (cap / "sensors" / "rgbd" / "rig.json").exists():
        log(f"  placing three Kinects ({opts.kinect_seconds:g} s of RGB-D)")
        write_kinects(cap, seed=seed, seconds=opts.kinect_seconds, log=quiet)


def bench_localization(cap: Path, opts: BenchOptions, capture) -> dict:
    """Accuracy and speed of the real localizer on frames rendered along the true path."""

    queries = cap / "work" / "bench" / f"queries_{opts.localize_width}_every{opts.localize_every}"
    if not (queries / "query_poses.json").exists():
        headcam_queries(cap, queries, opts.localize_every, opts.localize_width)
    loc = queries / "localization.json"
    for stale in (loc, stats_path(loc)):
        stale.unlink(missing_ok=True)
    t0 = time.perf_counter()
    summary = run_localize(
        capture.output("map"),
        queries / "query_camera.json",
        loc,
        capture.config.localize,
        images=queries / "images",
        log=lambda *_: None,
    )
    seconds = time.perf_counter() - t0
    found, reference = json.loads(loc.read_text()), json.loads((queries / "query_poses.json").read_text())
    _, dp, dr = frame_errors(found, reference)  # per localized frame, for the plot
    frames = json.loads(stats_path(loc).read_text())["frames"]
    stages = next(iter(frames.values()))["seconds"].keys() if frames else ()
    split = {k: float(np.mean([s["seconds"][k] for s in frames.values()])) for k in stages}
    return {
        **localization_errors(found, reference),
        "fps": summary["fps"],
        "seconds": seconds,
        "width": opts.localize_width,
        "workers": capture.config.localize.workers,
        "top_k": capture.config.localize.top_k,
        "stage_seconds_per_frame": split,
        "frame_errors": {
            "position_m": [round(float(v), 6) for v in dp],
            "rotation_deg": [round(float(v), 5) for v in dr],
        },
    }


def clear_fits(cap: Path) -> None:
    """Remove earlier fits and metrics, so that every fit is timed and runs the current code."""
    shutil.rmtree(cap / "work" / "fit", ignore_errors=True)
    for pattern in ("result.*", ".result.*", "metrics.*", ".metrics.*"):
        for path in (cap / "work").glob(pattern):
            path.unlink()


def step_time(cap: Path, overrides: list[str], steps: int = 30) -> float:
    """Milliseconds per Adam step of the modified algorithm on the first 100-frame window."""

    capture = Capture.open(cap, [o for o in overrides if not o.startswith("fit.steps=")] + [f"fit.steps={steps}"])
    conf = capture.config.fit
    problem = fit.build_problem(
        capture.output("imu"),
        capture.output("localize"),
        capture.input("scan"),
        capture.work,
        capture.config,
        "modified",
        capture.root,
        log=lambda *_: None,
    )
    stop = min(conf.window, len(problem.init_pose))
    fit.optimize_window(problem, 0, stop, 0, None)  # warm-up
    t0 = time.perf_counter()
    fit.optimize_window(problem, 0, stop, 0, None)
    return 1000.0 * (time.perf_counter() - t0) / steps


def bench_fit(cap: Path, opts: BenchOptions, seed: int) -> dict:
    """Both fits from scratch (timed) on a simulated localization, then the evaluation."""

    quiet = lambda *_: None  # noqa: E731
    simulate_capture_localization(cap, seed=seed)
    imu.run_capture(Capture.open(cap, opts.fit_overrides), log=quiet)
    clear_fits(cap)
    seconds = {}
    for algorithm in ("main", "modified"):
        t0 = time.perf_counter()
        fit.run_capture(Capture.open(cap, opts.fit_overrides), algorithm=algorithm, log=quiet)
        seconds[algorithm] = time.perf_counter() - t0
    metrics = json.loads(Path(evaluate.run_capture(Capture.open(cap, opts.fit_overrides), log=quiet)).read_text())
    frames = int(metrics["frames"])
    return {
        "methods": metrics["methods"],
        "ground_truth": metrics["notes"].get("ground_truth"),
        "frames": frames,
        "fit_seconds": seconds,
        "fit_frames_per_second": {a: frames / s for a, s in seconds.items()},
        "step_ms": step_time(cap, opts.fit_overrides),
    }


def bench_rgbd(cap: Path, opts: BenchOptions) -> dict:
    """Register the Kinects, extract the clouds (timed), and the Chamfer distances."""

    quiet = lambda *_: None  # noqa: E731
    rgbd = cap / "work" / "rgbd"
    for name in ("registration.json", "clouds.npz", "chamfer.json"):
        (rgbd / name).unlink(missing_ok=True)
    capture = Capture.open(cap, opts.fit_overrides)
    t0 = time.perf_counter()
    registration = json.loads(Path(gt.run_register(capture, log=quiet)).read_text())
    register_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    clouds_path = gt.run_cloud(capture, log=quiet)
    cloud_s = time.perf_counter() - t0
    chamfer = json.loads(Path(gt.run_chamfer(capture, log=quiet)).read_text())
    truth = json.loads((cap / "gt" / "rgbd.json").read_text())["cameras"]
    cameras = {}
    for name, entry in registration["cameras"].items():
        est = np.asarray(entry["depth_to_world"], float)
        ref = np.asarray(truth[name]["depth_to_world"], float)
        dp, dr = pose_errors(est[None], ref[None])
        start = np.asarray(entry["stages"]["localize"]["depth_to_world"], float)
        dp0, dr0 = pose_errors(start[None], ref[None])
        cameras[name] = {
            "position_error_cm": 100.0 * float(dp[0]),
            "rotation_error_deg": float(dr[0]),
            "localized_position_error_cm": 100.0 * float(dp0[0]),
            "localized_rotation_error_deg": float(dr0[0]),
        }
    speed = cloud_speed(clouds_path)
    return {
        "cameras": cameras,
        "register_seconds": register_s,
        "cloud_seconds": cloud_s,
        **speed,
        "chamfer": {
            m: {k: v for k, v in c.items() if k != "per_frame"}
            for m, c in chamfer.items()
            if isinstance(c, dict) and "chamfer_cm" in c
        },
        "chamfer_per_frame": {
            m: c["per_frame"]["chamfer_cm"] for m, c in chamfer.items() if isinstance(c, dict) and "per_frame" in c
        },
    }


def cloud_speed(clouds_path: Path) -> dict:
    """Per-frame figures of ``hps gt cloud`` from its clouds.npz: medians of the DBSCAN time and
    of the whole extraction of a frame (reading the PNGs to the kept points)."""
    with np.load(clouds_path) as z:
        frames = len(z["times_s"])
        return {
            "frames": frames,
            "foreground_points_per_frame": float(z["count_foreground"].mean()),
            "points_per_frame": float(z["count_kept"].mean()),
            "dbscan_ms": float(np.median(z["dbscan_ms"])),
            "frame_ms": float(np.median(z["frame_ms"])),
        }


def bench_seed(opts: BenchOptions, seed: int, log=print) -> dict:
    """One seed's figures: from ``<capture>/work/bench.json`` when kept with the same settings."""

    cap = opts.root / capture_name(opts.preset, opts.realism, seed)
    kept = cap / "work" / BENCH_FILE
    if kept.exists() and not opts.rerun:
        try:
            old = json.loads(kept.read_text())
            if old.get("settings") == opts.settings():
                log(f"seed {seed}: kept figures from {kept} (--rerun measures again)")
                return old
        except ValueError:
            pass
    log(f"seed {seed}: {cap}")
    started = time.perf_counter()
    prepare_capture(cap, opts, seed, log)
    capture = Capture.open(cap, opts.fit_overrides)
    t0 = time.perf_counter()
    map_stage.run_capture(capture, log=lambda *_: None)
    log(f"  map: {time.perf_counter() - t0:.0f} s")
    t0 = time.perf_counter()
    loc = bench_localization(cap, opts, capture)
    log(
        f"  localization: {loc['localized']}/{loc['frames']} frames, {loc['fps']} frames/s "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    t0 = time.perf_counter()
    fitted = bench_fit(cap, opts, seed)
    log(
        f"  fit: main {fitted['fit_seconds']['main']:.0f} s, modified {fitted['fit_seconds']['modified']:.0f} s, "
        f"root error {100 * fitted['methods']['hps_modified']['root_error_m']:.1f} cm (modified) "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    result = {"settings": opts.settings(), "seed": seed, "capture": str(cap), "localization": loc, "fit": fitted}
    if opts.rgbd:
        t0 = time.perf_counter()
        result["rgbd"] = bench_rgbd(cap, opts)
        ch = result["rgbd"]["chamfer"].get("hps_modified", {}).get("chamfer_cm")
        log(f"  rgbd: Chamfer {'n/a' if ch is None else f'{ch:.2f} cm'} (modified) ({time.perf_counter() - t0:.0f} s)")
    result["seconds"] = time.perf_counter() - started
    write_atomic(kept, json.dumps(result, indent=1) + "\n")
    return result


# --------------------------------------------------------------------------- the report


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def summarize(runs: list[dict]) -> dict:
    """Means over seeds of every figure the report shows."""
    out = {"methods": {}, "localization": {}, "fit": {}, "rgbd": None}
    for m in METHODS:
        out["methods"][m] = {k: _mean(r["fit"]["methods"][m].get(k) for r in runs) for k in COLUMNS}
        out["methods"][m]["chamfer_cm"] = (
            _mean(r.get("rgbd", {}).get("chamfer", {}).get(m, {}).get("chamfer_cm") for r in runs)
            if runs[0].get("rgbd")
            else None
        )
    loc = [r["localization"] for r in runs]
    out["localization"] = {
        "frames": int(sum(x["frames"] for x in loc)),
        "localized": int(sum(x["localized"] for x in loc)),
        "wrong": int(sum(x.get("wrong", 0) for x in loc)),
        "position_median_cm": _mean(100.0 * x["position_median_m"] for x in loc if "position_median_m" in x),
        "rotation_median_deg": _mean(x["rotation_median_deg"] for x in loc if "rotation_median_deg" in x),
        "fps": _mean(x["fps"] for x in loc),
        "width": loc[0]["width"],
        "workers": loc[0]["workers"],
        "top_k": loc[0]["top_k"],
    }
    out["fit"] = {
        "frames": _mean(r["fit"]["frames"] for r in runs),
        "step_ms": _mean(r["fit"]["step_ms"] for r in runs),
        **{f"{a}_seconds": _mean(r["fit"]["fit_seconds"][a] for r in runs) for a in ("main", "modified")},
        **{
            f"{a}_frames_per_second": _mean(r["fit"]["fit_frames_per_second"][a] for r in runs)
            for a in ("main", "modified")
        },
    }
    if runs[0].get("rgbd"):
        rg = [r["rgbd"] for r in runs]
        cams = [c for x in rg for c in x["cameras"].values()]
        out["rgbd"] = {
            "cameras": len(cams),
            "position_error_cm_max": max(c["position_error_cm"] for c in cams),
            "rotation_error_deg_max": max(c["rotation_error_deg"] for c in cams),
            "position_error_cm_mean": _mean(c["position_error_cm"] for c in cams),
            "rotation_error_deg_mean": _mean(c["rotation_error_deg"] for c in cams),
            "dbscan_ms": _mean(x["dbscan_ms"] for x in rg),
            "frame_ms": _mean(x["frame_ms"] for x in rg),
            "foreground_points_per_frame": _mean(x["foreground_points_per_frame"] for x in rg),
            "register_seconds": _mean(x["register_seconds"] / max(len(x["cameras"]), 1) for x in rg),
            "gt_chamfer_cm": _mean(x["chamfer"].get("gt", {}).get("chamfer_cm") for x in rg),
        }
    return out


def _cell(value, digits: int = 2) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def summary_table(summary: dict) -> str:
    """The accuracy table (methods as rows), with the RGB-D Chamfer column when measured."""
    keys = list(COLUMNS)
    titles = [COLUMNS[k][0] for k in keys]
    chamfer = summary["rgbd"] is not None
    if chamfer:
        titles.append("RGB-D Chamfer (cm)")
    lines = ["| method | " + " | ".join(titles) + " |", "|---|" + "---:|" * len(titles)]
    digits = {"mpjpe_mm": 2, "jitter": 0, "head_rot_error_deg": 2}
    for m in METHODS:
        row = summary["methods"][m]
        cells = [_cell(None if row[k] is None else row[k] * COLUMNS[k][1], digits.get(k, 2)) for k in keys]
        if chamfer:
            cells.append(_cell(row["chamfer_cm"]))
        lines.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(width: float, height: float, cols: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib: heavy, only to plot  # noqa: PLC0415
    from matplotlib.figure import Figure  # matplotlib: heavy, only to plot  # noqa: PLC0415

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, cols)


def _png(fig) -> bytes:

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def plot_accuracy(runs: list[dict]) -> bytes:
    """Per method: root error and head-camera error, one bar per seed and the mean."""
    fig, axes = _figure(11, 4, 3)
    x = np.arange(len(METHODS))
    w = 0.8 / len(runs)
    for ax, (key, title, scale) in zip(
        axes,
        (
            ("root_error_m", "root error (cm)", 100.0),
            ("head_pos_error_m", "head-camera position error (cm)", 100.0),
            ("jitter", "jitter (m/s³)", 1.0),
        ),
    ):
        for i, r in enumerate(runs):
            vals = [
                np.nan if r["fit"]["methods"][m][key] is None else r["fit"]["methods"][m][key] * scale for m in METHODS
            ]
            ax.bar(x + (i - (len(runs) - 1) / 2) * w, vals, w, label=f"seed {r['seed']}")
        ax.set_xticks(x, [LABELS[m] for m in METHODS], rotation=20)
        ax.set_yscale("log")  # IMU-only drifts an order of magnitude further than the rest
        ax.set_title(title + ", log scale")
    axes[0].legend(fontsize="small")
    return _png(fig)


def plot_localization(runs: list[dict]) -> bytes:
    """The cumulative distribution of the localized frames' position and rotation errors."""
    fig, axes = _figure(10, 4, 2)
    for r in runs:
        fe = r["localization"]["frame_errors"]
        n = r["localization"]["frames"]
        for ax, key, scale in ((axes[0], "position_m", 100.0), (axes[1], "rotation_deg", 1.0)):
            v = np.sort(np.asarray(fe[key], float) * scale)
            ax.step(v, np.arange(1, len(v) + 1) / max(n, 1), where="post", label=f"seed {r['seed']}")
    axes[0].set(xscale="log", xlabel="position error (cm)", ylabel="share of frames", title="localization: position")
    axes[1].set(xscale="log", xlabel="rotation error (°)", ylabel="share of frames", title="localization: rotation")
    for ax in axes:
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    return _png(fig)


def plot_fit_speed(runs: list[dict]) -> bytes:
    """Seconds per fit for each algorithm and seed."""
    fig, ax = _figure(6, 4)
    x = np.arange(2)
    w = 0.8 / len(runs)
    for i, r in enumerate(runs):
        ax.bar(
            x + (i - (len(runs) - 1) / 2) * w,
            [r["fit"]["fit_seconds"][a] for a in ("main", "modified")],
            w,
            label=f"seed {r['seed']} ({r['fit']['frames']} frames)",
        )
    ax.set_xticks(x, ["HPS main", "HPS modified"])
    ax.set(ylabel="seconds per capture", title="fit time")
    ax.legend(fontsize="small")
    return _png(fig)


def plot_rgbd(runs: list[dict]) -> bytes:
    """The Chamfer distance per RGB-D frame, per method, for each seed."""
    fig, axes = _figure(5 * len(runs), 4, len(runs))
    axes = np.atleast_1d(axes)
    for ax, r in zip(axes, runs):
        for m, values in r["rgbd"]["chamfer_per_frame"].items():
            ax.plot(np.asarray(values, float), label=LABELS.get(m, m), linestyle="--" if m == "gt" else "-")
        ax.set(xlabel="RGB-D frame", ylabel="Chamfer distance (cm)", title=f"seed {r['seed']}")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize="small")
    return _png(fig)


def _environment() -> dict:

    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).resolve().parent,
                timeout=10,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "commit": commit,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def write_report(out: Path, opts: BenchOptions, runs: list[dict]) -> Path:
    """report/index.md and its figures, index.md last."""
    summary = summarize(runs)
    env = _environment()
    pictures = {
        "accuracy.png": plot_accuracy(runs),
        "localization.png": plot_localization(runs),
        "fit_speed.png": plot_fit_speed(runs),
    }
    if summary["rgbd"]:
        pictures["rgbd.png"] = plot_rgbd(runs)
    table = summary_table(summary)
    loc, fit, rg = summary["localization"], summary["fit"], summary["rgbd"]
    seeds = ", ".join(str(r["seed"]) for r in runs)
    md = [
        "# HPS benchmark report",
        "",
        f"`{opts.preset}` preset, {opts.realism} world, seeds {seeds}; {env['date']}; {env['cpus']} CPUs ({env['machine']}), "
        f"Python {env['python']}, OMP_NUM_THREADS={env['omp_num_threads'] or 'unset'}"
        + (f", commit {env['commit']}" if env["commit"] else "")
        + ".",
        "",
        "Reproduce: `hps bench --out "
        + str(out)
        + f" --preset {opts.preset} --realism {opts.realism} --seeds {' '.join(map(str, opts.seeds))}"
        + (f" --steps {opts.steps}" if opts.steps else "")
        + "`.",
        "",
        "## Accuracy (mean over seeds)",
        "",
        f"Each method against the ground truth of {_cell(fit['frames'], 0)} frames per capture (`hps evaluate`); "
        + (
            "the fits use a simulated localization (1 cm and 0.5° of noise, 10 % missing, 3 % wrong). "
            if opts.realism == "clean"
            else "the fits use the hard world's simulated localization (2 to 6 cm and 0.5 to 2° of noise, a "
            "drifting bias, blank-wall gaps, wrong bursts of 1 to 10 s on false places, a texture-poor zone; "
            "`hps_core.synth.localization`). "
        )
        + "The RGB-D Chamfer distance is between the clouds of three virtual Kinects, segmented by background "
        "subtraction and DBSCAN, and each method's body surface.",
        "",
        table,
        "![accuracy](accuracy.png)",
        "",
        "## Localization",
        "",
        f"The real localizer on every {opts.localize_every}th frame of the true head-camera path, rendered at "
        f"{loc['width']} px through the GoPro-like lens ({loc['workers']} "
        f"process{'es' if loc['workers'] != 1 else ''}, top {loc['top_k']} retrieved images).",
        "",
        "| seed | frames | localized | wrong (> 0.5 m or 5°) | median position (cm) | median rotation (°) | frames/s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in runs:
        x = r["localization"]
        md.append(
            f"| {r['seed']} | {x['frames']} | {100 * x['localized_fraction']:.1f} % | {x.get('wrong', 0)} | "
            f"{_cell(100 * x['position_median_m'] if 'position_median_m' in x else None)} | "
            f"{_cell(x.get('rotation_median_deg'), 3)} | {_cell(x['fps'])} |"
        )
    md += [
        f"| **all** | {loc['frames']} | {100 * loc['localized'] / max(loc['frames'], 1):.1f} % | {loc['wrong']} | "
        f"{_cell(loc['position_median_cm'])} | {_cell(loc['rotation_median_deg'], 3)} | {_cell(loc['fps'])} |",
        "",
        "Seconds per frame and process, by stage (first seed): "
        + ", ".join(f"{k} {v:.3f}" for k, v in runs[0]["localization"]["stage_seconds_per_frame"].items())
        + ".",
        "",
        "![localization](localization.png)",
        "",
        "## Fit speed",
        "",
        "| algorithm | seconds per capture | frames/s |",
        "|---|---:|---:|",
        f"| HPS main | {_cell(fit['main_seconds'], 1)} | {_cell(fit['main_frames_per_second'], 1)} |",
        f"| HPS modified | {_cell(fit['modified_seconds'], 1)} | {_cell(fit['modified_frames_per_second'], 1)} |",
        "",
        f"One Adam step of the modified algorithm on a 100-frame window: {_cell(fit['step_ms'], 1)} ms.",
        "",
        "![fit speed](fit_speed.png)",
        "",
    ]
    if rg:
        md += [
            "## RGB-D ground truth",
            "",
            f"Three virtual Kinects per capture ({opts.kinect_seconds:g} s at 30 fps), registered in three stages "
            "(the localizer on the colour image, point-to-plane ICP on the averaged empty depth, corrections + "
            "final ICP).",
            "",
            "| seed | camera | localized: position (cm) | rotation (°) | registered: position (cm) | rotation (°) |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for r in runs:
            for name, c in r["rgbd"]["cameras"].items():
                md.append(
                    f"| {r['seed']} | {name} | {c['localized_position_error_cm']:.2f} | "
                    f"{c['localized_rotation_error_deg']:.3f} | {c['position_error_cm']:.2f} | "
                    f"{c['rotation_error_deg']:.3f} |"
                )
        md += [
            "",
            f"Per 3-camera frame (median, {_cell(rg['foreground_points_per_frame'], 0)} foreground points): "
            f"DBSCAN {_cell(rg['dbscan_ms'], 1)} ms ({_cell(1000 / rg['dbscan_ms'], 0)} frames/s against the "
            f"30 fps target), the whole extraction (reading the PNGs, subtraction, unprojection, DBSCAN) "
            f"{_cell(rg['frame_ms'], 1)} ms ({_cell(1000 / rg['frame_ms'], 0)} frames/s). Registration: "
            f"{_cell(rg['register_seconds'], 1)} s per camera. The ground-truth motion itself scores a "
            f"Chamfer distance of {_cell(rg['gt_chamfer_cm'])} cm: the floor set by depth noise and "
            "the sampling of the body.",
            "",
            "![rgbd](rgbd.png)",
            "",
        ]
    out.mkdir(parents=True, exist_ok=True)
    for name, data in pictures.items():
        write_atomic(out / name, data)
    write_atomic(
        out / "summary.json",
        json.dumps(
            {"environment": env, "options": opts.settings(), "seeds": opts.seeds, "summary": summary, "runs": runs},
            indent=1,
        )
        + "\n",
    )
    write_atomic(out / "summary.md", table)
    write_atomic(out / "index.md", "\n".join(md) + "\n")
    return out / "index.md"


def _bench_seed_task(opts: BenchOptions, seed: int) -> dict:
    return bench_seed(opts, seed, log=lambda line: print(f"seed {seed}: {line}", flush=True))


def bench_seeds_on_ray(opts: BenchOptions, log=print) -> list[dict]:
    """Each seed as one Ray task (``ray_cpus`` CPUs; retried once when its worker or node
    dies), their figures in the seeds' order. The seeds then share the nodes: their speed
    figures are those of a node that runs other seeds beside them."""
    import ray  # ray: heavy, only with --ray  # noqa: PLC0415

    from hps_core.cluster import ray_cluster, require_shared_paths  # noqa: PLC0415

    opts.root.mkdir(parents=True, exist_ok=True)
    with ray_cluster(opts.ray, log):
        require_shared_paths([opts.root])
        task = ray.remote(num_cpus=max(1, opts.ray_cpus), max_retries=1)(_bench_seed_task)
        refs = [task.remote(opts, seed) for seed in opts.seeds]
        runs = []
        try:
            for ref in refs:
                try:
                    runs.append(ray.get(ref))
                except ray.exceptions.RayTaskError as exc:
                    if isinstance(exc.cause, InputError):
                        raise exc.cause from None
                    raise
        except BaseException:  # an error or Ctrl-C: stop the seeds not finished
            # Only those: cancelling a finished task raced with its reply inside Ray 2.61 and
            # crashed the driver ("Tried to complete task that was not pending").
            for ref in refs[len(runs) :]:
                ray.cancel(ref)
            raise
    return runs


def run_bench(opts: BenchOptions, log=print) -> Path:
    opts.check()
    runs = bench_seeds_on_ray(opts, log) if opts.ray else [bench_seed(opts, seed, log) for seed in opts.seeds]
    index = write_report(Path(opts.out), opts, runs)
    log(f"wrote {index}")
    return index
