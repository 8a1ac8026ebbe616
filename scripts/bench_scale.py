"""Localization on one machine against Ray, side by side in one run.

    python scripts/bench_scale.py [--out DIR] [--frames 120] [--chunk 16] [--seed 0]

1. The synthetic ``bench`` capture (clean world) and its scan-mode database, reused when
   ``--out`` holds them (``scripts/bench_localize.py --out`` makes the same), and
   ``--frames`` consecutive head-camera frames from a third of the way along the path, at
   1024 px.
2. The frames localized three ways, with today's defaults otherwise (ivf search, top 40):
   one process; ``--workers 2`` (forked processes); ``--ray`` with 2 Localizer actors of one
   CPU each on a Ray started on this machine, chunks of ``--chunk`` frames. Each run's
   output must be the same.
3. The cost of Ray: starting it here, building the actors (each loads the database and its
   index), and the round trip of one chunk without its work (an empty chunk, averaged over
   50), against the seconds of a chunk's work.

Prints a table of frames per second; the README's scaling estimate for 100k frames is made
from these figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_localize import bench_capture  # noqa: E402  (the bench capture and its database)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=120, help="consecutive 1024-px frames localized per run")
    parser.add_argument("--chunk", type=int, default=16, help="frames per Ray chunk")
    args = parser.parse_args(argv)

    import ray

    from hps_core.config import LocalizeSection
    from hps_core.stages.localize import LocalizerActor, run_localize
    from hps_core.synth.queries import headcam_queries

    out = args.out or Path(tempfile.mkdtemp(prefix="hps_bench_scale_"))
    capture, db = bench_capture(out, args.seed, "clean")
    quiet = lambda *_: None  # noqa: E731
    queries = out / f"queries_scale_{args.frames}"
    if not (queries / "query_poses.json").exists():
        n = len(json.loads((capture / "gt" / "headcam_poses.json").read_text()))
        headcam_queries(capture, queries, 1, 1024, first=n // 3, count=args.frames)
    camera, images = queries / "query_camera.json", queries / "images"

    rows, outputs = [], {}
    for name, conf in (
        ("1 process", LocalizeSection()),
        ("--workers 2", LocalizeSection(workers=2)),
        (
            f"--ray, 2 actors of 1 CPU, chunks of {args.chunk}",
            LocalizeSection(ray="local", ray_actors=2, ray_chunk=args.chunk),
        ),
    ):
        loc = out / "scale" / name.split(",")[0].strip("-").replace(" ", "_") / "localization.json"
        for stale in (loc, loc.with_name("localization_stats.json")):
            stale.unlink(missing_ok=True)
        t = time.perf_counter()
        summary = run_localize(db, camera, loc, conf, images=images, log=quiet)
        wall = time.perf_counter() - t
        outputs[name] = json.loads(loc.read_text())
        rows.append((name, summary["new"], wall))
        print(f"{name}: {summary['new']} frames in {wall:.1f} s, {summary['new'] / wall:.2f} frames/s", flush=True)

    # What Ray costs: its start, the actors' construction, one chunk's round trip without work.
    t = time.perf_counter()
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    start_s = time.perf_counter() - t
    remote = ray.remote(num_cpus=1)(LocalizerActor)
    t = time.perf_counter()
    actors = [remote.remote(db, camera, LocalizeSection(), None, images) for _ in range(2)]
    ray.get([a.__ray_ready__.remote() for a in actors])
    setup_s = time.perf_counter() - t
    ray.get(actors[0].localize.remote([]))
    t = time.perf_counter()
    for _ in range(50):
        ray.get(actors[0].localize.remote([]))
    round_trip_ms = 1000 * (time.perf_counter() - t) / 50
    for actor in actors:
        ray.kill(actor)
    t = time.perf_counter()
    ray.shutdown()
    shutdown_s = time.perf_counter() - t

    single = rows[0][1] / rows[0][2]
    print()
    print("| run | frames | seconds | frames/s | against 1 process |")
    print("|---|---:|---:|---:|---:|")
    for name, frames, wall in rows:
        print(f"| {name} | {frames} | {wall:.1f} | {frames / wall:.2f} | {frames / wall / single:.2f} x |")
    ray_frames, ray_wall = rows[2][1], rows[2][2]
    steady = ray_frames / max(ray_wall - start_s - setup_s, 1e-9)
    chunk_work_s = args.chunk / (steady / 2)  # one actor's seconds for one chunk
    print()
    print(
        f"Ray here: start {start_s:.1f} s, shutdown {shutdown_s:.1f} s, 2 actors built in {setup_s:.1f} s "
        f"(the database and its index, once per actor); {steady:.2f} frames/s without them"
    )
    print(
        f"per chunk: {round_trip_ms:.1f} ms of round trip without work, against {chunk_work_s:.1f} s of work "
        f"({args.chunk} frames on one actor): {100 * round_trip_ms / 1000 / chunk_work_s:.2f} %"
    )
    same = outputs[rows[0][0]] == outputs[rows[1][0]] == outputs[rows[2][0]]
    print(f"outputs identical across the three runs: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
