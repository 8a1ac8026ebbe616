"""The ``hps`` command line.

Exit status: 0 success, 2 bad input (one line on stderr naming the file and the
problem), 1 internal failure. ``--debug`` shows tracebacks.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Callable, Sequence

from hps_core.errors import InputError


def _cmd_inspect(args: argparse.Namespace) -> int:
    from hps_core.scene_summary import format_summary, summarize_scene

    summary = summarize_scene(args.file)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hps",
        description="HPS: full-body pose and location in a pre-scanned scene from body-worn IMUs and a head camera.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override a config value (after capture.toml), e.g. --set body.model=smpl",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("inspect", help="summarise a scene file (PLY, OBJ, GLB): points, bounds, colours",
                       description="Summarise a scene file (PLY, OBJ, GLB/GLTF).")
    p.add_argument("file", help="the file to summarise")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_inspect)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
        print(f"hps: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
