"""Localization accuracy and speed on a synthetic ``bench`` capture.

    python scripts/bench_localize.py [--seed 0] [--realism hard] [--out DIR] [--every 10] [--width 640]

1. ``hps synth --preset bench --realism REALISM`` (scene, scan and every database station;
   reused when ``--out`` already holds it), then ``hps map`` in scan mode. In the hard world
   (the default) the query frames have that frame's blur, exposure, noise and compression.
2. **Accuracy**: every ``--every``-th frame of the true head-camera path, rendered at
   ``--width`` through the GoPro-like lens, localized; the share localized and the
   median position and rotation errors against the truth.
   Targets: >= 95 % localized, median <= 3 cm and <= 0.5 degrees. Also printed: the
   share localized but wrong (more than 0.5 m or 5 degrees off).
   The ivf accuracy run is repeated with the temporal check (the frames' times from their
   numbers, ``localize.frame_rate``), which rejects poses that jump against the frames
   around them, and once more with every optional check measured (co-visibility, agreement
   with retrieval, ambiguity): a table of what each threshold would leave localized and
   wrong, alone and with the temporal check.
3. **Speed**: ``--speed-frames`` frames rendered at 1024 x 576 (the default maximum side),
   localized with one and with two processes, and with 40 (the default), 20 and 10
   retrieved images; frames per second and the split per stage (per frame, in one
   process's time).
   Target: >= 3 frames per second on 2 cores. The accuracy run and the default speed run
   are repeated with ``localize.search = "ivf"`` (one approximate faiss search over the
   database instead of one exact product per retrieved image), side by side.
4. **Tracking**: ``--video-frames`` consecutive frames from a third of the way along the
   path, at 1024 px, localized every one in full and with ``localize.track = --track``
   (a keyframe in full, then that many frames tracked by optical flow), both with the
   temporal check. Target: >= 10 frames/s on 2 cores at the accuracy of full localization.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def bench_capture(out: Path, seed: int, realism: str) -> tuple[Path, Path]:
    """The synthetic ``bench`` capture under ``out/capture`` (made when missing) and its
    scan-mode database ``out/database.h5`` (photos unchanged since the last build are
    reused): (the capture, the database)."""
    from hps_core.config import MapSection
    from hps_core.stages.mapping import map_scan
    from hps_core.synth.generate import synthesize

    capture = out / "capture"
    quiet = lambda *_: None  # noqa: E731
    if not (capture / "gt" / "headcam_poses.json").exists():
        t = time.perf_counter()
        synthesize(capture, "bench", seed, log=quiet, realism=realism)
        print(f"synth bench (seed {seed}, {realism}): {time.perf_counter() - t:.0f} s")
    db_dir = capture / "scene" / "database"
    db = out / "database.h5"
    t = time.perf_counter()
    summary = map_scan(
        capture / "scene" / "scan.ply",
        db_dir / "images",
        db_dir / "cameras.json",
        db_dir / "poses.json",
        db,
        MapSection(),
        log=quiet,
    )
    print(
        f"map (scan): {summary['images']} photos, {summary['keypoints_3d']:,} 3D keypoints, "
        f"{time.perf_counter() - t:.1f} s"
    )
    return capture, db


CHECKS_RUN = "accuracy, ivf, every optional check measured"
CHECKS = [
    ("none (the default)", lambda s: True),
    *((f"`min_support_views = {v}`", lambda s, v=v: s["support_views"] >= v) for v in (3, 5, 8)),
    *((f"`min_retrieval_agreement = {v}`", lambda s, v=v: s["retrieval_agreement"] >= v) for v in (0.2, 0.4)),
    *((f"`max_ambiguity = {v}`", lambda s, v=v: s["ambiguity"] < v) for v in (0.6, 0.4)),
    ("`min_inlier_ratio = 0.1`", lambda s: s["inliers"] >= 0.1 * s["unique_matches"]),
]


def check_tradeoffs(localization: dict, stats: dict, queries: Path, fps: float) -> str:
    """The optional checks' trade-off, as a markdown table: each threshold applied to the
    stats of a run that measured them all, alone and then with the temporal check (as the
    stage runs it), as shares of the frames localized and localized wrong."""
    from hps_core.config import LocalizeSection
    from hps_core.localization.temporal import temporal_outliers
    from hps_core.outputs import pose_from_json
    from hps_core.synth.queries import frame_errors

    found = {k: v for k, v in localization.items() if v is not None}
    keys, dp, dr = frame_errors(found, json.loads((queries / "query_poses.json").read_text()))
    wrong = dict(zip(keys, (dp > 0.5) | (dr > 5.0)))
    window = LocalizeSection().temporal_window_s
    n = len(localization)
    lines = [
        "| check | localized | wrong | localized, + temporal check | wrong, + temporal check |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, passes in CHECKS:
        kept = [k for k in keys if passes(stats[k])]
        bad = np.array([wrong[k] for k in kept], bool)
        if len(kept) >= 3:
            out, _ = temporal_outliers(
                np.array([int(k) / fps for k in kept]), np.stack([pose_from_json(found[k]) for k in kept]), window
            )
        else:
            out = np.zeros(len(kept), bool)
        lines.append(
            f"| {label} | {100 * len(kept) / n:.1f} % | {100 * bad.sum() / n:.1f} % ({bad.sum()}) | "
            f"{100 * (~out).sum() / n:.1f} % | {100 * (bad & ~out).sum() / n:.1f} % ({(bad & ~out).sum()}) |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--realism", choices=("clean", "hard"), default="hard")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--speed-frames", type=int, default=30)
    parser.add_argument("--video-frames", type=int, default=300, help="consecutive frames of the tracking runs")
    parser.add_argument("--track", type=int, default=9, help="tracked frames per keyframe in the tracking run")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(2)
    from hps_core.config import LocalizeSection, load_config
    from hps_core.stages.localize import run_localize
    from hps_core.synth.queries import headcam_queries, localization_errors

    out = args.out or Path(tempfile.mkdtemp(prefix="hps_bench_localize_"))
    capture, db = bench_capture(out, args.seed, args.realism)
    quiet = lambda *_: None  # noqa: E731

    rows = []
    fps = load_config(capture / "capture.toml").capture.fps
    clock = {"frame_rate": fps}  # the query images are named by frame number: the temporal check runs
    runs = [
        ("accuracy", args.width, args.every, 2, 40, {"search": "exact"}),
        ("accuracy, ivf", args.width, args.every, 2, 40, {"search": "ivf"}),
        ("accuracy, ivf, temporal check", args.width, args.every, 2, 40, {"search": "ivf", **clock}),
        # every optional check measured (an ambiguity that nothing reaches: none rejects)
        (CHECKS_RUN, args.width, args.every, 2, 40, {"search": "ivf", "max_ambiguity": float("inf")}),
        ("speed, 1 process", 1024, None, 1, 40, {"search": "exact"}),
        *((f"speed, 2 processes, top {k}", 1024, None, 2, k, {"search": "exact"}) for k in (40, 20, 10)),
        ("speed, 2 processes, top 40, ivf", 1024, None, 2, 40, {"search": "ivf"}),
        ("video, every frame in full, ivf", 1024, "video", 2, 40, {"search": "ivf", **clock}),
        (
            f"video, tracking {args.track} per keyframe, ivf",
            1024,
            "video",
            2,
            40,
            {"search": "ivf", "track": args.track, **clock},
        ),
    ]
    for name, width, every, workers, top, settings in runs:
        queries = out / f"queries_{width}_{every or 'speed'}"
        if not (queries / "query_poses.json").exists():
            if every == "video":  # consecutive frames from the middle of the path
                n = len(json.loads((capture / "gt" / "headcam_poses.json").read_text()))
                headcam_queries(capture, queries, 1, width, first=n // 3, count=args.video_frames)
            else:
                if every is None:  # spread the speed frames over the whole path
                    n = len(json.loads((capture / "gt" / "headcam_poses.json").read_text()))
                    every = max(1, n // args.speed_frames)
                headcam_queries(capture, queries, every, width)
        loc = queries / "localization.json"
        for stale in (loc, queries / "localization_stats.json"):
            stale.unlink(missing_ok=True)
        result = run_localize(
            db,
            queries / "query_camera.json",
            loc,
            LocalizeSection(workers=workers, top_k=top, **settings),
            images=queries / "images",
            log=quiet,
        )
        errors = localization_errors(
            json.loads(loc.read_text()), json.loads((queries / "query_poses.json").read_text())
        )
        stats = json.loads((queries / "localization_stats.json").read_text())["frames"]
        if name == CHECKS_RUN:
            tradeoff = check_tradeoffs(json.loads(loc.read_text()), stats, queries, fps)
        full = [s for s in stats.values() if not s.get("tracked")]
        split = {k: float(np.mean([s["seconds"][k] for s in full])) for k in full[0]["seconds"]}
        rows.append((name, width, result, errors, split))

    print()
    print(
        "| run | frame width | frames | localized | wrong (> 0.5 m or 5 deg) | median position | median rotation "
        "| frames/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, width, result, e, _ in rows:
        print(
            f"| {name} | {width} | {e['frames']} | {100 * e['localized_fraction']:.1f} % | "
            f"{100 * e.get('wrong', 0) / max(e['frames'], 1):.1f} % | "
            f"{100 * e.get('position_median_m', np.nan):.2f} cm | {e.get('rotation_median_deg', np.nan):.3f} deg | "
            f"{result['fps']:.2f} |"
        )
    print()
    print(
        "per-stage seconds per frame: "
        + "; ".join(
            f"{name} {width}px: " + ", ".join(f"{k} {v:.3f}" for k, v in split.items())
            for name, width, _, _, split in rows
        )
    )
    for label, acc in (("exact", rows[0][3]), ("ivf", rows[1][3]), ("ivf, temporal check", rows[2][3])):
        print(
            f"accuracy ({label}): {100 * acc['localized_fraction']:.1f} % localized (target >= 95 %), median "
            f"{100 * acc.get('position_median_m', np.nan):.2f} cm (<= 3 cm), "
            f"{acc.get('rotation_median_deg', np.nan):.3f} deg (<= 0.5 deg)"
        )
    print()
    print(tradeoff)
    speed, ivf = rows[5][2], rows[8][2]
    print(
        f"speed: {speed['fps']:.2f} frames/s at 1024 px with the default top 40 and 2 processes, exact matching; "
        f"{ivf['fps']:.2f} with localize.search = ivf (target >= 3); top 10, exact: {rows[7][2]['fps']:.2f} frames/s"
    )
    full, tracked = rows[9], rows[10]
    print(
        f"tracking: {tracked[2]['fps']:.2f} frames/s on {tracked[3]['frames']} consecutive frames at 1024 px "
        f"(target >= 10), {100 * tracked[3]['localized_fraction']:.1f} % localized, "
        f"{100 * tracked[3].get('wrong', 0) / max(tracked[3]['frames'], 1):.1f} % wrong, median "
        f"{100 * tracked[3].get('position_median_m', np.nan):.2f} cm; every frame in full: {full[2]['fps']:.2f} "
        f"frames/s, {100 * full[3]['localized_fraction']:.1f} % localized, "
        f"{100 * full[3].get('wrong', 0) / max(full[3]['frames'], 1):.1f} % wrong, median "
        f"{100 * full[3].get('position_median_m', np.nan):.2f} cm"
    )
    print(f"files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
