"""canest.progress: silent off a terminal, a readable line on one."""

from __future__ import annotations

import io

from canest.progress import ProgressBar


class FakeTty(io.StringIO):
    encoding = "utf-8"

    def isatty(self) -> bool:
        return True


def test_silent_when_not_a_tty() -> None:
    stream = io.StringIO()  # isatty() is False
    bar = ProgressBar("run", stream=stream)
    assert not bar.enabled
    with bar:
        for k in range(1000):
            bar(k + 1, 1000)
    assert stream.getvalue() == ""


def test_draws_on_a_tty_and_ends_the_line() -> None:
    stream = FakeTty()
    with ProgressBar("run", stream=stream, unit="steps") as bar:
        assert bar.enabled
        bar(1, 100)
        bar(100, 100)
    out = stream.getvalue()
    assert out.startswith("\rrun ")
    assert "%" in out and "steps" in out
    assert out.endswith("\n")


def test_leave_false_erases_the_line() -> None:
    stream = FakeTty()
    with ProgressBar("run", stream=stream, leave=False) as bar:
        bar(1, 10)
    assert stream.getvalue().endswith("\r")
    assert "\n" not in stream.getvalue()


def test_calls_between_redraws_do_nothing() -> None:
    stream = FakeTty()
    bar = ProgressBar("run", stream=stream, interval=3600.0)
    bar(1, 10**9)  # the first call starts the clock; the second measures the rate
    bar(2, 10**9)
    first = stream.getvalue()
    for k in range(3, 10_000):
        bar(k, 10**9)
    assert stream.getvalue() == first  # a whole hour of work not done yet: no redraw


def test_render_shows_percentage_rate_and_eta() -> None:
    bar = ProgressBar("sim", stream=io.StringIO(), unit="steps")
    line = bar.render(30_000, 60_000, elapsed=1.0, columns=100)
    assert "sim  50% |" in line
    assert "30k/60k steps" in line
    assert "30k steps/s" in line
    assert "ETA 0:01" in line
    assert len(line) <= 100
    done = bar.render(60_000, 60_000, elapsed=2.0)
    assert "100%" in done and "in 0:02" in done


def test_render_with_an_unknown_total_shows_the_count_and_rate() -> None:
    bar = ProgressBar("replay", stream=io.StringIO(), unit="frames")
    line = bar.render(1234, None, elapsed=2.0)
    assert "%" not in line
    assert "1.23k frames" in line and "617 frames/s" in line
