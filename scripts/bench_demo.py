"""Time `make demo`'s job (`hps demo`) from nothing, install excluded, against its budget.

    .venv/bin/python scripts/bench_demo.py [--out /tmp/bench_demo] [--keep]

Runs ``hps demo --out OUT`` in a fresh folder (the synthetic capture, every stage, the
result video) with an empty HPS cache, as on a fresh machine, and prints the seconds of
every step and stage, the total, and the ratio to the 15-minute budget of a 2-core machine.
The figures are only meaningful on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUDGET_S = 15 * 60


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None, help="the demo folder (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the demo folder")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_demo_")) / "demo_out"
    if out.exists():
        shutil.rmtree(out)
    cache = Path(tempfile.mkdtemp(prefix="bench_demo_cache_"))
    env = {**os.environ, "HPS_CACHE_DIR": str(cache)}
    env.pop("HPS_MOTION_LIBRARY", None)
    hps = Path(sys.executable).with_name("hps")
    t0 = time.perf_counter()
    result = subprocess.run([str(hps), "demo", "--out", str(out)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    shutil.rmtree(cache, ignore_errors=True)
    if result.returncode != 0:
        print(result.stdout[-3000:], result.stderr[-3000:], sep="\n")
        return result.returncode
    report = json.loads(result.stdout[result.stdout.index("{") : result.stdout.rindex("}") + 1])
    rows = [(f"synth: {k}", v) for k, v in report.pop("synth", {}).items()]
    total = report.pop("total", None)
    rows += [(k, v) for k, v in report.items() if isinstance(v, (int, float))]
    print(f"hps demo --out {out}  ({os.cpu_count()} CPUs)")
    print(f"{'step':<28}{'seconds':>10}")
    for name, seconds in rows:
        print(f"{name:<28}{seconds:>10.1f}")
    print(f"{'total (hps demo)':<28}{total:>10.1f}")
    print(f"{'wall (with start-up)':<28}{wall:>10.1f}")
    print(f"budget {BUDGET_S} s: {wall / BUDGET_S:.2f} of it ({'within' if wall <= BUDGET_S else 'OVER'})")
    metrics = out / "work" / "metrics.json"
    if metrics.exists():
        summary = json.loads(metrics.read_text())
        roots = {name: round(100 * m["root_error_m"], 2) for name, m in summary["methods"].items()}
        print("root error (cm):", ", ".join(f"{name} {cm}" for name, cm in roots.items()))
        if summary.get("filter"):
            f = summary["filter"]
            print(
                f"filter: {f['wrong']} wrong localizations, {f['wrong_removed_share']:.1%} of them removed, "
                f"{f['good_rejected_share']:.1%} of the right ones rejected"
            )
    if not args.keep and args.out is None:
        shutil.rmtree(out.parent, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
