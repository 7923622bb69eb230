"""mascore.progress: a bar with an ETA on a terminal, plain lines elsewhere, nothing if quiet."""

from __future__ import annotations

import io

from mascore.progress import Progress, eta_text


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_every_10_s_with_an_eta():
    out, clock = io.StringIO(), Clock()
    bar = Progress("simulate x", 1000, stream=out, clock=clock)
    for k in range(1, 1001):
        clock.t += 0.05                      # 50 s in all
        bar.update(k)
    bar.done()
    lines = out.getvalue().splitlines()
    assert len(lines) == 5 and lines[-1] == "simulate x: 100 % (1000 of 1000), 50 s"
    assert lines[0].startswith("simulate x:  20 % (2") and "ETA 40 s" in lines[0]


def test_a_bar_redrawn_on_a_terminal_and_quiet_is_silent():
    out, clock = Tty(), Clock()
    bar = Progress("simulate x", 10, stream=out, clock=clock, width=10)
    clock.t += 1.0
    bar.update(5)
    bar.done()
    text = out.getvalue()
    assert text.startswith("\rsimulate x [#####.....]  50 % ETA 1 s") and text.endswith("\n")
    q = io.StringIO()
    Progress("x", 10, stream=q, quiet=True, clock=clock).done()
    assert q.getvalue() == ""


def test_eta_text():
    assert [eta_text(s) for s in (4.4, 187, 3723)] == ["4 s", "3:07", "1:02:03"]
