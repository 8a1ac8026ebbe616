"""Synthetic-capture generation time per step.

    python scripts/bench_synth.py [--preset tiny] [--realism hard] [--seed 0] [--out DIR]

Budgets on a 2-core CPU (excluding the one-time Anny build): tiny <= 90 s,
demo <= 10 min, bench none.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BUDGET_S = {"tiny": 90.0, "demo": 600.0, "bench": None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="tiny", choices=list(BUDGET_S))
    parser.add_argument("--realism", choices=("clean", "hard"), default="hard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)

    from hps_core.body.anny_model import load_anny
    from hps_core.synth.generate import synthesize

    load_anny()  # the one-time build is not part of the budget
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "capture"
        t0 = time.perf_counter()
        timings = synthesize(
            out,
            args.preset,
            args.seed,
            log=lambda msg: print(f"{time.perf_counter() - t0:7.1f} s  {msg}", flush=True),
            realism=args.realism,
        )
        total = time.perf_counter() - t0
    print(f"hps synth --preset {args.preset} --realism {args.realism} --seed {args.seed}")
    print(f"{'step':<14} {'seconds':>8}")
    for name, sec in timings.items():
        print(f"{name:<14} {sec:>8.1f}")
    print(f"{'total':<14} {total:>8.1f}")
    budget = BUDGET_S[args.preset]
    if budget is not None:
        print(f"budget {budget:.0f} s: {'PASS' if total <= budget else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
