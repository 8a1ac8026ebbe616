"""Headless batch: fit, render or run the whole pipeline on several captures, each in its
own process, one log each; on one machine, or on a Ray cluster.

    blender -b --python scripts/hps_batch.py -- fit CAPTURE [CAPTURE ...] [--algorithm main|modified]
    blender -b --python scripts/hps_batch.py -- render CAPTURE [...] --out video.mp4 [render options]
    python scripts/hps_batch.py fit ...          (the same with the bpy module from PyPI)
    python scripts/hps_batch.py run CAPTURE ...  (`hps run`: every stage, each skipped when up to date)
    python scripts/hps_batch.py fit CAPTURE ... --ray [ADDRESS]   (one Ray task per capture)

Arguments after ``--`` are the script's (Blender keeps the ones before). CAPTURE may be a
glob (``'captures/*'``; quote it, Blender does not expand it). With several captures,
``render --out`` is a folder (``DIR/<capture name>.mp4``) or a pattern with ``{name}``;
with one it is the MP4 itself; without it each capture's ``work/render_<source>.mp4``.

Each capture runs in a child process of the same kind (Blender, or this Python), so a bad
input, a crash or a leak in one leaves the others alone; everything the child prints goes
to ``CAPTURE/work/logs/batch_<command>.log`` and, prefixed with the capture's name, to this
console. At the end a summary names every capture that failed and its error line. Exit
status: 0 all ok, 2 when a capture failed on bad input, 1 when one failed internally.

With ``--ray`` each capture's child runs inside one Ray task (``--ray-cpus`` CPUs reserved,
OMP_NUM_THREADS set to it) on whichever node has room: ``--ray`` alone starts a Ray of this machine's
CPUs, ``--ray auto`` / ``HOST:PORT`` / ``ray://HOST:PORT`` joins a running cluster
(``hps_core.cluster``). Every node must see the captures (and this repository) at the same
paths. A task whose node or child dies (a crash, a signal) is retried twice; one that failed
on bad input or internally is not (it would again). The summary and exit status are the
same as without Ray, and each capture's log stays in its own folder.
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import time
from pathlib import Path

SCRIPT = Path(__file__).resolve()
ROOT = SCRIPT.parents[1]
ERROR_PREFIX = "hps_batch: error: "
INTERNAL_PREFIX = "hps_batch: internal error: "


def setup_path(root: Path = ROOT) -> list[str]:
    """Make ``hps_core`` and ``hps_blender`` importable inside a Blender binary: the repo root
    first, then the repo's ``.venv`` site-packages when its Python version is this one's (or
    ``$HPS_SITE_PACKAGES``). Returns the entries added."""
    added = []
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    candidates = [str(root)]
    if os.environ.get("HPS_SITE_PACKAGES"):
        candidates.append(os.environ["HPS_SITE_PACKAGES"])
    for venv_lib in (
        root / ".venv" / "lib" / version / "site-packages",
        root / ".venv" / "Lib" / "site-packages",
    ):  # Windows
        if venv_lib.is_dir() and (venv_lib.parent.name == version or os.name == "nt"):
            candidates.append(str(venv_lib))
    for i, entry in enumerate(candidates):
        if entry not in sys.path:
            sys.path.insert(i, entry)
            added.append(entry)
    return added


def script_args(argv: list[str]) -> list[str]:
    """The script's own arguments: those after ``--`` when there is one (Blender's command
    line), else all but the program name."""
    return list(argv[argv.index("--") + 1 :]) if "--" in argv else list(argv[1:])


def blender_binary() -> str:
    """The Blender executable running this script, or '' for Python with the bpy module."""
    bpy = sys.modules.get("bpy")
    return str(getattr(getattr(bpy, "app", None), "binary_path", "") or "") if bpy else ""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hps_batch.py", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def common(p: argparse.ArgumentParser, example: str = "") -> None:
        p.add_argument("captures", nargs="+", metavar="CAPTURE", help="capture folders or globs")
        p.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="SECTION.KEY=VALUE",
            help="override a config value (after capture.toml)" + example,
        )
        p.add_argument(
            "--ray",
            nargs="?",
            const="local",
            metavar="ADDRESS",
            help="one Ray task per capture: alone, a Ray of this machine's CPUs; auto, HOST:PORT or "
            "ray://HOST:PORT, a running cluster",
        )
        p.add_argument("--ray-cpus", type=int, default=2, help="with --ray: CPUs (and threads) per capture (default 2)")

    p = sub.add_parser("fit", help="hps fit on each capture")
    common(p)
    p.add_argument("--algorithm", choices=("main", "modified"), help="default: fit.algorithm (modified)")
    p.add_argument("--steps", type=int, help="Adam steps per window")

    p = sub.add_parser("render", help="hps render on each capture")
    common(p, ", e.g. body.model=smpl")
    p.add_argument("--out", help="one capture: the .mp4; several: a folder, or a path with {name}")
    p.add_argument("--source", choices=("fit", "imu_only", "camera_only", "gt"), default="fit")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--engine", choices=("workbench", "eevee", "cycles"), default="workbench")
    p.add_argument("--split", action="store_true", help="follow view | real frame | estimated camera's view")
    p.add_argument("--no-audio", action="store_true")
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--last", type=int, default=-1)

    p = sub.add_parser("run", help="hps run on each capture: every stage, each skipped when up to date")
    common(p)
    return parser


# -- the parent: expand, run each capture in a child, summarize ---------------------------------


def expand_captures(patterns: list[str]) -> tuple[list[Path], list[str]]:
    """Captures named by ``patterns`` (globs expanded here, in sorted order, folders only;
    duplicates dropped) and the patterns that matched nothing."""
    captures, unmatched, seen = [], [], set()
    for pattern in patterns:
        if glob.has_magic(pattern):
            matches = [Path(m) for m in sorted(glob.glob(os.path.expanduser(pattern))) if Path(m).is_dir()]
            if not matches:
                unmatched.append(pattern)
        else:
            matches = [Path(pattern).expanduser()]
        for m in matches:
            key = os.path.realpath(m)
            if key not in seen:
                seen.add(key)
                captures.append(m)
    return captures, unmatched


def output_for(out: str | None, capture: Path, count: int) -> str | None:
    """The MP4 of ``capture`` for ``render --out out`` with ``count`` captures (None: the
    renderer's default). ValueError when several captures would share one file."""
    if not out:
        return None
    name = capture.resolve().name
    if "{name}" in out:
        return out.replace("{name}", name)
    path = Path(out).expanduser()
    if path.is_dir() or out.endswith(("/", os.sep)) or (count > 1 and not path.suffix):
        return str(path / f"{name}.mp4")
    if count > 1:
        raise ValueError(f"--out {out}: with {count} captures give a folder or a path with {{name}}")
    return out


def child_command(args: argparse.Namespace, capture: Path, out: str | None) -> list[str]:
    """The command line that runs ``args.command`` on one capture, in this same kind of process."""
    own = ["--child", args.command, str(capture)]
    if args.command == "fit":
        if args.algorithm:
            own += ["--algorithm", args.algorithm]
        if args.steps is not None:
            own += ["--steps", str(args.steps)]
    elif args.command == "render":
        own += [
            "--source",
            args.source,
            "--width",
            str(args.width),
            "--height",
            str(args.height),
            "--engine",
            args.engine,
            "--first",
            str(args.first),
            "--last",
            str(args.last),
        ]
        own += ["--split"] * args.split + ["--no-audio"] * args.no_audio
        if out:
            own += ["--out", out]
    for override in args.overrides:
        own += ["--set", override]
    binary = blender_binary()
    if binary:
        return [binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(SCRIPT), "--", *own]
    return [sys.executable, str(SCRIPT), *own]


def run_child(command: list[str], log_path: Path | None, name: str) -> tuple[int, str]:
    """Run one capture's child, its output to ``log_path`` and (prefixed) to stdout:
    (exit status, its error line)."""
    error = ""
    log = None
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(log_path, "w", encoding="utf-8")
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} $ {' '.join(command)}\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = None
    try:
        proc = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            errors="replace",
            bufsize=1,
            env=env,
        )
        for line in proc.stdout:
            if log is not None:
                log.write(line)
                log.flush()
            sys.stdout.write(f"[{name}] {line}")
            sys.stdout.flush()
            text = line.strip()
            if text.startswith(ERROR_PREFIX):
                error = text[len(ERROR_PREFIX) :]
            elif text.startswith(INTERNAL_PREFIX):
                error = text[len("hps_batch: ") :]
        rc = proc.wait()
    except KeyboardInterrupt:
        if proc is not None:
            proc.terminate()
            proc.wait()
        raise
    finally:
        if log is not None:
            log.close()
    if rc != 0 and not error:
        error = f"exit status {rc} (crashed? see {log_path})" if log_path else f"exit status {rc}"
    return rc, error


def run_batch(args: argparse.Namespace) -> int:
    captures, unmatched = expand_captures(args.captures)
    results: list[tuple[str, str, str]] = []  # (capture, "ok" | "bad input" | "failed", detail)
    for pattern in unmatched:
        results.append((pattern, "bad input", f"{pattern}: no capture folder matches"))
    outs = {}
    if args.command == "render":
        try:
            outs = {c: output_for(args.out, c, len(captures)) for c in captures}
        except ValueError as exc:
            print(f"{ERROR_PREFIX}{exc}", file=sys.stderr)
            return 2
    jobs = []
    for capture in captures:
        if not capture.is_dir():
            results.append((str(capture), "bad input", f"{capture}: capture folder does not exist"))
            continue
        log_path = capture / "work" / "logs" / f"batch_{args.command}.log"
        jobs.append((capture, child_command(args, capture, outs.get(capture)), log_path))
    if args.ray and jobs:
        setup_path()
        from hps_core.errors import InputError

        try:
            outcomes = run_on_ray(args, jobs)
        except InputError as exc:  # no cluster there, or a node that does not see the captures
            print(f"{ERROR_PREFIX}{exc}", file=sys.stderr)
            return 2
    else:
        outcomes = []
        for i, (capture, command, log_path) in enumerate(jobs, 1):
            print(f"hps_batch: [{i}/{len(jobs)}] {args.command} {capture}", flush=True)
            t0 = time.perf_counter()
            rc, error = run_child(command, log_path, capture.name or str(capture))
            outcomes.append((rc, error, time.perf_counter() - t0))
    for (capture, _, log_path), (rc, error, seconds) in zip(jobs, outcomes):
        if rc == 0:
            results.append((str(capture), "ok", f"{seconds:.1f} s, log {log_path}"))
        else:
            results.append((str(capture), "bad input" if rc == 2 else "failed", f"{error} (log {log_path})"))
    failed = [r for r in results if r[1] != "ok"]
    print(f"\nhps_batch {args.command}: {len(results) - len(failed)} ok, {len(failed)} failed")
    for capture, status, detail in results:
        print(f"  {'ok    ' if status == 'ok' else 'FAILED'}  {capture}: {detail}")
    if not failed:
        return 0
    return 1 if any(r[1] == "failed" for r in failed) else 2


class ChildDied(RuntimeError):
    """A capture's child ended by a signal (killed, out of memory): worth another try."""


def run_capture_task(command: list[str], log_path: str, name: str) -> tuple[int, str, float]:
    """One capture on a Ray worker: its child as without Ray, (exit status, error line,
    seconds). A child killed by a signal raises ChildDied, which Ray retries."""
    t0 = time.perf_counter()
    rc, error = run_child(command, Path(log_path), name)
    if rc < 0:
        raise ChildDied(f"{name}: the child ended by signal {-rc}")
    return rc, error, time.perf_counter() - t0


def run_on_ray(args: argparse.Namespace, jobs: list) -> list[tuple[int, str, float]]:
    """Each job as one Ray task (``--ray-cpus`` CPUs, retried twice when its worker, node or
    child dies), their outcomes in the jobs' order. Ctrl-C cancels the tasks (their children
    are terminated) and re-raises."""
    import ray

    from hps_core.cluster import ray_cluster, require_shared_paths

    outcomes = []
    with ray_cluster(args.ray, log=lambda line: print(f"hps_batch: {line}", flush=True)):
        require_shared_paths([ROOT] + [capture for capture, _, _ in jobs])
        task = ray.remote(num_cpus=max(1, args.ray_cpus), max_retries=2, retry_exceptions=[ChildDied])(run_capture_task)
        refs = []
        for i, (capture, command, log_path) in enumerate(jobs, 1):
            print(f"hps_batch: [{i}/{len(jobs)}] {args.command} {capture} (a Ray task)", flush=True)
            refs.append(task.remote(command, str(log_path), capture.name or str(capture)))
        try:
            for ref in refs:
                try:
                    outcomes.append(ray.get(ref))
                except (ray.exceptions.RayTaskError, ray.exceptions.RayError) as exc:
                    outcomes.append((1, f"its Ray task failed: {str(exc).strip().splitlines()[-1]}", 0.0))
        except KeyboardInterrupt:
            for ref in refs:
                ray.cancel(ref)  # KeyboardInterrupt in the task: run_child terminates its child
            raise
    return outcomes


# -- the child: one capture, in this process --------------------------------------------------------


def run_one(args: argparse.Namespace) -> int:
    from hps_core.errors import InputError

    capture = args.captures[0]
    try:
        if args.command == "fit":
            from hps_core.capture import Capture
            from hps_core.stages import fit

            overrides = list(args.overrides) + ([f"fit.steps={args.steps}"] if args.steps is not None else [])
            out = fit.run_capture(
                Capture.open(capture, overrides), algorithm=args.algorithm, log=lambda line: print(line, flush=True)
            )
        elif args.command == "run":
            from hps_core.capture import Capture
            from hps_core.workflows.run import run_pipeline

            run_pipeline(Capture.open(capture, args.overrides), log=lambda line: print(line, flush=True))
            out = capture
        else:
            from hps_core.stages.render import render_video

            out = render_video(
                capture,
                args.out,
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
        print(f"hps_batch: done: {out}", flush=True)
        return 0
    except InputError as exc:
        print(f"{ERROR_PREFIX}{exc}", flush=True)
        return 2
    except KeyboardInterrupt:
        print("hps_batch: interrupted", flush=True)
        return 130
    except Exception as exc:  # an internal failure: keep the traceback in the log
        import traceback

        traceback.print_exc(file=sys.stdout)
        print(f"{INTERNAL_PREFIX}{type(exc).__name__}: {exc}", flush=True)
        return 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(script_args(sys.argv if argv is None else argv))
    setup_path()
    if args.child:
        return run_one(args)
    return run_batch(args)


if __name__ == "__main__":
    # Blender swallows a --python script's exceptions and exits 0: always exit here, with the
    # status, so that it comes through `blender -b`.
    try:
        code = main()
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        code = exc.code if isinstance(exc.code, int) else 2
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.exit(code)
