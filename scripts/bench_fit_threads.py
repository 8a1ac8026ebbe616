"""The fit's speed against its torch threads, on an idle machine and with another process
busy: the milliseconds of one Adam step of the modified algorithm on a 100-frame window.

    python scripts/bench_fit_threads.py [--preset tiny] [--realism hard] [--threads 1 2 0] [--root DIR]

The capture is made as scripts/bench_fit.py makes it (kept under --root). "busy" runs a
pure-Python spin loop in a second process for the measurement, as another job on a shared
2-core machine would. ``fit.threads`` 0 is torch's default (every core). The target (issue
18): at most 25 ms a step on one core while another process loads the other.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="tiny", choices=("tiny", "demo", "bench"))
    parser.add_argument("--realism", choices=("clean", "hard"), default="hard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2, 0])
    parser.add_argument("--steps", type=int, default=30, help="timed Adam steps per measurement")
    parser.add_argument("--root", type=Path, default=Path("/tmp/hps_bench_fit"))
    args = parser.parse_args(argv)

    import torch
    from bench_fit import prepare

    from hps_core.workflows.bench import step_time

    log = lambda *a: print(*a, flush=True)  # noqa: E731
    cap = prepare(args.root, args.preset, args.seed, log, args.realism)
    rows = []
    for load in ("idle", "busy"):
        spinner = None
        if load == "busy":
            spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(1.0)
        try:
            for threads in args.threads:
                ms = step_time(cap, [f"fit.threads={threads}"], steps=args.steps)
                rows.append((load, threads, ms))
                log(f"{load}: fit.threads={threads}: {ms:.1f} ms per step")
        finally:
            if spinner is not None:
                spinner.kill()
                spinner.wait()
    default = torch.get_num_threads()
    print(f"\n{args.preset} preset, {args.realism} world, seed {args.seed}; torch's default: {default} threads")
    print(f"{'load':<6}{'fit.threads':>12}{'ms per step':>14}")
    for load, threads, ms in rows:
        label = f"{threads}" if threads else f"0 ({default})"
        print(f"{load:<6}{label:>12}{ms:>14.1f}")
    busy_one = [ms for load, threads, ms in rows if load == "busy" and threads == 1]
    if busy_one:
        ok = busy_one[0] <= 25.0
        print(f"\n  {'PASS' if ok else 'FAIL'}  one step, 1 thread, other core busy <= 25 ms: {busy_one[0]:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
