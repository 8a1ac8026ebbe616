"""Progress of the long stages (map, localize, fit, synth's renders, gt), on a terminal and off one.

On a terminal, a tqdm bar on stderr. When stderr is a file or a pipe (a log, a CI job, the
Blender extension reading a background job), a bar would be one endless line, so instead a
plain line goes through ``log`` every ``every_s`` seconds, and one at the end::

    localize: 240/1798 frames (13%), 2.1 frames/s, about 12 min left
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

EVERY_S = 10.0


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class Progress:
    """``with Progress("localize", total=1798, unit="frame") as p: ... p.update()``.

    ``total`` may be None (unknown). ``terminal`` forces the bar on or off (default: whether
    stderr is a terminal). ``clock`` is for tests."""

    def __init__(
        self,
        desc: str,
        total: int | None = None,
        unit: str = "frame",
        log=print,
        every_s: float = EVERY_S,
        terminal: bool | None = None,
        clock=time.monotonic,
    ):
        self.desc, self.total, self.unit, self.log, self.every_s, self.clock = desc, total, unit, log, every_s, clock
        self.n = 0
        self.postfix = ""
        self._bar = None
        if terminal is None:
            terminal = sys.stderr.isatty()
        if terminal:
            self._bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, file=sys.stderr)
        self._start = self._last = clock()
        self._closed = False

    @property
    def terminal(self) -> bool:
        """Whether the bar is drawn (a terminal) rather than plain lines."""
        return self._bar is not None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> bool:
        self.close(finished=exc[0] is None)
        return False

    def set_postfix(self, text: str) -> None:
        self.postfix = text
        if self._bar is not None:
            self._bar.set_postfix_str(text)

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
            return
        now = self.clock()
        if now - self._last >= self.every_s:
            self._last = now
            self.log(self.line(now))

    def line(self, now: float | None = None) -> str:
        """The plain progress line."""
        elapsed = max((self.clock() if now is None else now) - self._start, 1e-9)
        rate = self.n / elapsed
        units = self.unit if self.unit.endswith("s") else self.unit + "s"
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        text = f"{self.desc}: {done} {self.unit if self.n == 1 and not self.total else units}"
        if self.total:
            text += f" ({100.0 * self.n / self.total:.0f}%)"
        text += f", {rate:.1f} {units}/s" if rate >= 1 or self.n == 0 else f", {1 / rate:.1f} s per {self.unit}"
        if self.total and 0 < self.n < self.total and rate > 0:
            text += f", about {_duration((self.total - self.n) / rate)} left"
        if self.postfix:
            text += f" [{self.postfix}]"
        return text

    def close(self, finished: bool = True) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif finished and self.n:
            self.log(self.line() + f", done in {_duration(self.clock() - self._start)}")
