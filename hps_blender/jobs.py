"""Background ``hps`` commands that a UI polls without ever waiting on them (no bpy):
``hps fit`` (:class:`FitJob`) and ``hps render`` (:class:`RenderJob`).

The CLI's output (stdout and stderr, merged so the log keeps their order) is read line by
line by a daemon thread into a queue and into a log file; :meth:`CliJob.poll` only drains
the queue. The CLI ends a failed run with one line ``hps: error: FILE: PROBLEM`` and exit
status 2 (``hps: internal error: ...``, status 1, for a bug). Cancelling interrupts the
process group (SIGINT: the CLI stops as on Ctrl-C, cleaning up its temporary files) and
kills it after a grace period.

Off a terminal the fit logs one line per window once it is done
(``hps_core/stages/fit.py``)::

    fitting 299 frames in 4 window(s) of 100, 100 Adam steps each, algorithm modified, batched ...
    fit modified: 1/4 windows done; window 2 (frames 90-189) in 2.6 s, checkpoint batched_window_0001.npz

besides a timed progress line every 10 s (``hps_core.progress``), and its checkpoints in
``work/fit/<algorithm>/`` make the next run resume. The renderer
logs ``render: <what> NN%`` lines (``hps_blender/video.py``).
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

RUNNING, DONE, FAILED, CANCELLED = "running", "done", "failed", "cancelled"
GRACE_S = 5.0
_WINDOWS = re.compile(r"fitting \d+ frames in (\d+) window")
# "fit main: 2/4 windows done; window 3 (frames 180-279) in 3.0 s, ...": windows done so far
# (the batched schedule finishes them out of order). The timed progress lines ("fit main:
# 450/1200 steps (38%), ... [window 2/4]") name the window under way.
_WINDOW_DONE = re.compile(r"^fit \w+: (\d+)/(\d+) windows done")
_PERCENT = re.compile(r"^render: (.*?)\s(\d+)%$")
_ERROR_PREFIXES = ("hps: error: ", "hps: internal error: ", "hps: interrupted")
_EOF = None


def parse_progress(line: str, windows: int | None) -> tuple[int | None, int | None]:
    """(windows finished, windows in all) that a fit's log line tells, (None, windows) when
    it tells nothing new. ``windows``: the count known so far."""
    m = _WINDOW_DONE.search(line.strip())
    if m:
        return int(m.group(1)), int(m.group(2))
    m = _WINDOWS.search(line)
    if m:
        return 0, int(m.group(1))
    return None, windows


def default_cli() -> list[str]:
    return [sys.executable, "-m", "hps_core.cli"]


class CliJob:
    """``argv`` in a subprocess, logged to ``log_path`` (None: no log), run in ``cwd``.

    After :meth:`start`, call :meth:`poll` as often as the UI likes; ``status``,
    ``progress`` (0..1), ``message`` (the last line; on failure the CLI's error, FILE:
    PROBLEM) and :meth:`describe` tell where it stands. Subclasses read their progress
    from the lines (:meth:`_progress`)."""

    def __init__(self, argv, log_path=None, cwd=None, grace_s: float = GRACE_S):
        self._argv = [str(a) for a in argv]
        self.log_path = Path(log_path) if log_path else None
        self.cwd = cwd
        self.grace_s = grace_s
        self.status = "new"
        self.progress = 0.0
        self.message = ""
        self.last_line = ""
        self.error_line = ""
        self.returncode: int | None = None
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        self._proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self._cancel_at: float | None = None
        self._killed = False

    @property
    def argv(self) -> list[str]:
        return self._argv

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def start(self):
        """Start the process (OSError when the command cannot run)."""
        if self._proc is not None:
            raise RuntimeError("this job was started already")
        log = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            log = open(self.log_path, "w", encoding="utf-8")
            log.write(f"# {' '.join(self.argv)}\n# started {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            log.flush()
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONIOENCODING="utf-8")
        # Its own session: a Ctrl-C in Blender's terminal is not the job's.
        session = (
            {"start_new_session": True}
            if os.name == "posix"
            else {"creationflags": getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0)}
        )
        try:
            self._proc = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=self.cwd,
                text=True,
                encoding="utf-8",
                errors="replace",
                bufsize=1,
                **session,
            )
        except OSError:
            if log is not None:
                log.close()
            raise
        self.status = RUNNING
        self._reader = threading.Thread(target=self._read, args=(self._proc, log), name="HPS job output", daemon=True)
        self._reader.start()
        return self

    def _read(self, proc: subprocess.Popen, log) -> None:
        try:
            for line in proc.stdout:
                self._queue.put(line.rstrip("\r\n"))
                if log is not None:
                    log.write(line)
                    log.flush()
            rc = proc.wait()
            if log is not None:
                log.write(f"# exit status {rc}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        finally:
            if log is not None:
                log.close()
            proc.stdout.close()
            self._queue.put(_EOF)

    def poll(self) -> str:
        """Take in the new output, never waiting; the status."""
        if self.status != RUNNING:
            return self.status
        finished = False
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                break
            if line is _EOF:
                finished = True
                break
            self._take(line)
        if (
            self._cancel_at is not None
            and not finished
            and not self._killed
            and time.monotonic() - self._cancel_at > self.grace_s
        ):
            self._signal(kill=True)
        if finished:
            self.returncode = self._proc.wait()
            self._finish()
        return self.status

    def _take(self, line: str) -> None:
        self.lines.append(line)
        if not line.strip():
            return
        self.last_line = line.strip()
        if line.startswith(_ERROR_PREFIXES):
            self.error_line = line.removeprefix("hps: error: ").removeprefix("hps: ").strip()
        self._progress(line)

    def _progress(self, line: str) -> None:
        pass

    def _done_message(self) -> str:
        return self.last_line

    def _cancelled_message(self) -> str:
        return "cancelled"

    def _finish(self) -> None:
        rc = self.returncode
        if rc == 0:
            self.status, self.progress = DONE, 1.0
            self.message = self._done_message()
        elif self._cancel_at is not None:
            self.status = CANCELLED
            self.message = self._cancelled_message()
        else:
            self.status = FAILED
            self.message = self.error_line or f"exit status {rc}: {self.last_line or 'no output'}"

    def _signal(self, kill: bool) -> None:
        proc = self._proc
        if proc is None or proc.poll() is not None:
            return
        try:
            if os.name == "posix":
                os.killpg(proc.pid, signal.SIGKILL if kill else signal.SIGINT)
            elif kill:
                proc.kill()
            else:
                proc.terminate()
        except (ProcessLookupError, PermissionError):
            pass
        self._killed = self._killed or kill

    def cancel(self, wait: bool = False) -> str:
        """Interrupt the job; it is killed once ``grace_s`` has passed without it ending
        (by :meth:`poll`, or here when ``wait``). Returns the status."""
        if self.status != RUNNING:
            return self.status
        if self._cancel_at is None:
            self._cancel_at = time.monotonic()
            self._signal(kill=False)
        return self.wait(self.grace_s + 5.0) if wait else self.poll()

    def wait(self, timeout: float | None = None, interval: float = 0.05) -> str:
        """Poll until the job ends or ``timeout`` seconds pass; the status."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() == RUNNING and (deadline is None or time.monotonic() < deadline):
            time.sleep(interval)
        if self.status == RUNNING and self._killed:  # killed, its output not yet drained
            self._proc.wait()
            while self.poll() == RUNNING:
                time.sleep(interval)
        return self.status

    def describe(self) -> str:
        """One line for the UI: ``running: ...``, ``done: ...``, ``failed: ...``."""
        if self.status == RUNNING:
            if self._cancel_at is not None:
                return "running: cancelling"
            return f"running: {self._running_text()}"
        if self.status in (DONE, FAILED, CANCELLED):
            return f"{self.status}: {self.message}"
        return self.status

    def _running_text(self) -> str:
        return _short(self.last_line) if self.last_line else "starting"


class FitJob(CliJob):
    """``COMMAND fit CAPTURE --algorithm ALGORITHM [EXTRA...]``; ``command`` is the argv
    prefix that runs the CLI (``preferences.hps_command()``); ``log_path`` defaults to
    ``CAPTURE/work/logs/fit_<algorithm>.log`` (no log when the capture folder does not
    exist: the CLI reports that). Progress is windows done over windows."""

    def __init__(
        self, capture, algorithm: str = "modified", command=None, log_path=None, extra_args=(), grace_s: float = GRACE_S
    ):
        self.capture = Path(capture).absolute()
        self.algorithm = algorithm
        self.command = list(command) if command else default_cli()
        self.extra_args = list(extra_args)
        if log_path is None and self.capture.is_dir():
            from hps_core.outputs import log_file

            log_path = log_file(self.capture, f"fit_{algorithm}")
        super().__init__(self.argv, log_path, cwd=str(self.capture) if self.capture.is_dir() else None, grace_s=grace_s)
        self.windows: int | None = None
        self.windows_done = 0

    @property
    def argv(self) -> list[str]:
        return [*self.command, "fit", str(self.capture), "--algorithm", self.algorithm, *self.extra_args]

    def _progress(self, line: str) -> None:
        done, total = parse_progress(line, self.windows)
        if total:
            self.windows = total
        if done is not None and total:
            self.windows_done = done
            self.progress = min(1.0, done / total)

    def _cancelled_message(self) -> str:
        return "cancelled; the windows done so far are checkpointed, and a rerun resumes there"

    def _running_text(self) -> str:
        if self.windows:
            return f"window {min(self.windows_done + 1, self.windows)}/{self.windows}"
        return super()._running_text()


class RenderJob(CliJob):
    """``hps render ...`` (the whole ``argv``) writing ``out``; progress from its
    ``render: ... NN%`` lines. A render killed after the grace period leaves its
    temporary files, which are removed here."""

    def __init__(self, argv, log_path, out=None, grace_s: float = 10.0):
        super().__init__(argv, log_path, grace_s=grace_s)
        self.out = Path(out) if out else None
        self.message = "starting Blender"

    def _progress(self, line: str) -> None:
        match = _PERCENT.match(line)
        if match:
            self.progress = int(match.group(2)) / 100.0
            self.message = match.group(1)

    def _running_text(self) -> str:
        return self.message

    def _done_message(self) -> str:
        return f"wrote {self.out}" if self.out else "done"

    def _finish(self) -> None:
        super()._finish()
        if self._killed and self.out is not None:
            remove_partial_outputs(self.out)


def remove_partial_outputs(out: str | os.PathLike) -> list[Path]:
    """Remove what a killed render of ``out`` left beside it (its temporary MP4 and
    frames folder); the paths removed."""
    import shutil

    out = Path(out)
    removed = []
    leftovers = [*out.parent.glob(f".{out.stem}.*.tmp{out.suffix}"), *out.parent.glob(f".{out.stem}.frames.*")]
    for path in leftovers:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def _short(text: str, limit: int = 70) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
