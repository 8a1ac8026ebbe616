"""Progress lines of the long stages when their output is not a terminal (hps_core.progress)."""

from hps_core.progress import Progress


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_plain_lines_every_few_seconds_and_one_at_the_end():
    clock, lines = Clock(), []
    with Progress(
        "localize", total=100, unit="frame", log=lines.append, every_s=10, terminal=False, clock=clock
    ) as bar:
        for _ in range(100):
            clock.t += 0.5  # 2 frames/s
            bar.set_postfix("localized 7")
            bar.update()
    # 50 s: a line at 10, 20, 30, 40 and 50 s, then the closing line.
    assert len(lines) == 6, lines
    assert lines[0] == "localize: 20/100 frames (20%), 2.0 frames/s, about 40 s left [localized 7]"
    assert lines[-1] == "localize: 100/100 frames (100%), 2.0 frames/s [localized 7], done in 50 s"


def test_slow_units_unknown_totals_and_failures():
    clock, lines = Clock(), []
    bar = Progress("fit main", total=None, unit="window", log=lines.append, every_s=10, terminal=False, clock=clock)
    clock.t += 25.0
    bar.update()
    assert lines == ["fit main: 1 window, 25.0 s per window"]
    bar.close(finished=False)  # an interrupted stage says nothing more
    assert len(lines) == 1
    with Progress("map", total=3, log=lines.append, terminal=False, clock=clock):
        pass  # nothing was done: no closing line
    assert len(lines) == 1


def test_a_terminal_gets_the_bar_and_no_lines(capsys):
    lines = []
    with Progress("map", total=5, unit="photo", log=lines.append, terminal=True) as bar:
        assert bar.terminal
        bar.update(5)
    assert lines == [] and "map" in capsys.readouterr().err


def test_calibrations_status_line_off_a_terminal(capsys, monkeypatch):
    import hps_core.calibration.checkerboard as calibrate

    monkeypatch.setattr(calibrate, "_last_plain", [0.0])
    calibrate.tty_progress("calibrate: frame 10/900, board in 3 of 10 sampled")
    calibrate.tty_progress("calibrate: frame 20/900, board in 5 of 20 sampled")  # within 10 s: not shown
    calibrate.tty_progress("")
    seen = capsys.readouterr()
    assert seen.out.splitlines() == ["calibrate: frame 10/900, board in 3 of 10 sampled"] and seen.err == ""
