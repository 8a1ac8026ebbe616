"""Download the official weights of the learned features into the weights folder, on a
machine with a network (HPS itself never downloads anything).

    python scripts/fetch_weights.py                 # every file, into ~/.cache/hps/weights
    python scripts/fetch_weights.py superpoint_v1.pth superpoint_lightglue.pth --dir /data/weights

The files and their addresses are hps_core.localization.weights.WEIGHTS; each carries its
authors' licence (SuperPoint's is non-commercial). Then map and localize with, for example,
``--set map.extractor=superpoint --set map.matcher=lightglue`` (and ``map.weights_dir`` /
``localize.weights_dir`` when the folder is not the default).
"""

from __future__ import annotations

import argparse
import sys
import urllib.request

from hps_core.localization.weights import WEIGHTS, weights_dir


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", help=f"file names (default: all of {', '.join(WEIGHTS)})")
    parser.add_argument("--dir", default="", help="weights folder (default: $HPS_WEIGHTS_DIR or ~/.cache/hps/weights)")
    args = parser.parse_args(argv)
    unknown = [f for f in args.files if f not in WEIGHTS]
    if unknown:
        print(f"unknown weights files: {', '.join(unknown)} (known: {', '.join(WEIGHTS)})", file=sys.stderr)
        return 2
    folder = weights_dir(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    for name in args.files or list(WEIGHTS):
        target = folder / name
        if target.is_file() and target.stat().st_size > 0:
            print(f"{target}: already there")
            continue
        what, url = WEIGHTS[name]
        print(f"{what}: {url} -> {target}", flush=True)
        partial = target.with_suffix(target.suffix + ".part")
        urllib.request.urlretrieve(url, partial)
        partial.replace(target)
    return 0


if __name__ == "__main__":
    sys.exit(main())
