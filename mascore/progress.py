"""Progress of long work on stderr: a bar with an ETA on a terminal, plain lines otherwise.

    bar = Progress("simulate paper-a", total=80_000)
    for k in range(80_000):
        ...
        bar.update(k + 1)          # cheap: it writes at most every 0.2 s (terminal) / 10 s
    bar.done()

On a terminal one line is redrawn (``\\r``); when the stream is not a terminal (a log, CI)
a plain line is written every ``every_s`` seconds of wall clock and at the end, so that
a log stays readable.  ``quiet`` writes nothing.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

__all__ = ["Progress", "eta_text"]


def eta_text(seconds: float) -> str:
    """``42 s``, ``3:07`` or ``1:02:03``."""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"{s} s"
    m, s = divmod(s, 60)
    if m < 60:
        return f"{m}:{s:02d}"
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"


class Progress:
    """See the module docstring."""

    def __init__(self, label: str, total: int, *, stream: TextIO | None = None,
                 quiet: bool = False, every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, width: int = 30) -> None:
        self.label = label
        self.total = max(1, int(total))
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        self.clock = clock
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = 0.2 if self.tty else every_s
        self.width = width
        self.t0 = clock()
        self._next = self.t0 + self.every
        self.n = 0

    def line(self, n: int) -> str:
        frac = min(1.0, n / self.total)
        el = self.clock() - self.t0
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        pct = f"{100 * frac:3.0f} %"
        left = f"ETA {eta_text(eta)}" if frac < 1 and eta == eta else f"{eta_text(el)}"
        if self.tty:
            k = int(round(self.width * frac))
            return f"{self.label} [{'#' * k}{'.' * (self.width - k)}] {pct} {left}"
        return f"{self.label}: {pct} ({n} of {self.total}), {left}"

    def update(self, n: int) -> None:
        self.n = n
        if self.quiet:
            return
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.every
        self._write(self.line(n))

    def done(self) -> None:
        if not self.quiet:
            self._write(self.line(self.total), end=True)

    def _write(self, text: str, end: bool = False) -> None:
        if self.tty:
            self.stream.write("\r" + text + ("\n" if end else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
