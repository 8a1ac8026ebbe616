"""Benchmark of Algorithm 1 (the fit's localization filter) on synthetic captures.

    python scripts/bench_filter.py [--preset demo] [--realism hard] [--seeds 0 1 2] [--root DIR]

For each seed: the capture of scripts/bench_fit.py (synthesized without renders, a simulated
localization, `hps imu`), then the fit's filter alone (hps_core.stages.fit.filter_camera).
Prints per seed and on average: the share of the wrong localizations (off the true camera by
more than 0.5 m) removed, the share of the others rejected, the filtered track's error
(median, 95th percentile, worst) against the true camera, the measured noise, and what the
filter reported unresolved. Targets: >= 95 % of the wrong removed, <= 5 % of the good rejected.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="demo", choices=("tiny", "demo", "bench"))
    parser.add_argument("--realism", choices=("clean", "hard"), default="hard")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--root", type=Path, default=Path("/tmp/hps_bench_fit"))
    args = parser.parse_args(argv)

    from bench_fit import prepare

    from hps_core.body import load_body_model
    from hps_core.capture import Capture
    from hps_core.outputs import load_ground_truth
    from hps_core.stages.evaluate import filter_shares
    from hps_core.stages.fit import filter_camera, head_track, read_inputs

    log = lambda *a: print(*a, flush=True)  # noqa: E731
    rows = []
    for seed in args.seeds:
        cap = Capture.open(prepare(args.root, args.preset, seed, log, args.realism))
        inputs = read_inputs(cap.work / "imu.npz", cap.work / "localization.json")
        model = load_body_model(cap.config.body)
        head_rot, head_pos = head_track(model, inputs.imu_pose, inputs.imu_trans)
        t0 = time.perf_counter()
        filt = filter_camera(inputs, cap.config.fit, head_rot, head_pos)
        seconds = time.perf_counter() - t0
        # The frames both cover (the fit starts where the suit does; the suit of a capture
        # without video may record on after the truth).
        truth = load_ground_truth(cap.root / "gt").cam_poses[inputs.first_frame :, :3, 3]
        n = min(len(truth), len(inputs.loc_pos))
        shares = filter_shares(inputs.loc_pos, filt.removed, truth)
        track = np.linalg.norm(filt.t_f[:n] - truth[:n], axis=1)
        row = {
            "frames": n,
            "localized": shares["localized"],
            "wrong": shares["wrong"],
            "removed_wrong": 1.0 if shares["wrong_removed_share"] is None else shares["wrong_removed_share"],
            "rejected_good": shares["good_rejected_share"] or 0.0,
            "track_median_m": float(np.median(track)),
            "track_p95_m": float(np.percentile(track, 95)),
            "track_max_m": float(track.max()),
            "seconds": seconds,
        }
        rows.append(row)
        log(
            f"seed {seed}: {row['localized']} of {row['frames']} localized, {row['wrong']} wrong; removed "
            f"{100 * row['removed_wrong']:.1f} % of the wrong, rejected {100 * row['rejected_good']:.1f} % of the good; "
            f"track {100 * row['track_median_m']:.1f} cm median, {100 * row['track_p95_m']:.1f} p95, "
            f"{100 * row['track_max_m']:.1f} worst; noise {filt.stats['sigma_m']} m; "
            f"{len(filt.stats['unresolved'])} unresolved; {seconds:.2f} s"
        )
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
    print(f"\n{args.preset} preset, {args.realism} world, seeds {args.seeds}, mean over seeds")
    for k, v in mean.items():
        print(f"  {k:<16} {v:10.4f}")
    print("\ntargets")
    for name, ok in (
        ("removes >= 95 % of the wrong frames", mean["removed_wrong"] >= 0.95),
        ("rejects <= 5 % of the good frames", mean["rejected_good"] <= 0.05),
    ):
        print(f"  {'PASS' if ok else 'FAIL'}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
