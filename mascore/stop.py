"""A stop request that a signal handler can raise without deadlocking.

The obvious ``threading.Event`` is not safe from a signal handler:
``Event.set()`` takes the event's internal lock, and Python runs handlers on
the main thread between bytecodes.  When SIGTERM lands while the main thread is
inside ``Event.wait()`` on the same event, holding that lock for a few
bytecodes, the handler blocks on a lock its own thread holds and the process
hangs for good.  It happened to ``agentd run`` about once in 40 SIGTERMs while
it waited for the epoch (faulthandler showed ``on_signal -> Event.set`` under
``Event.wait``).

:class:`StopRequest` keeps the event's interface (``set``, ``is_set``,
``wait``) but ``set`` is one attribute store, and ``wait`` sleeps in short
slices, re-reading the flag.  A signal arriving during a slice is handled as
the sleep is resumed (PEP 475), so a stop is seen within one slice.

A stop that reaches an orphan (the parent that started the process is gone, as
when the launcher is killed outright and the parent-death signal arrives) has
nobody left to escalate it to SIGKILL.  The handler then arms ``alarm(2)`` with
SIGALRM's default action: the kernel ends the process ``orphan_grace_s`` later
if its own shutdown has not, whatever that shutdown is stuck in (a flush to a
viewer that is gone, a session close), GIL or not.
"""

from __future__ import annotations

import math
import os
import signal
import time

__all__ = ["ORPHAN_GRACE_S", "StopRequest"]

#: How long an orphan's shutdown may take before the kernel ends it (seconds).
ORPHAN_GRACE_S = 10.0


class StopRequest:
    """``threading.Event``-like stop flag, safe to set from a signal handler.

    Parameters
    ----------
    slice_s : float
        Longest single sleep inside :meth:`wait` (seconds): how long a stop can
        go unseen by a waiter.
    orphan_grace_s : float or None
        A stop signal received once the parent is gone ends the process this
        long after (rounded up to whole seconds) if it has not exited; None: never.

    Examples
    --------
    >>> stop = StopRequest()
    >>> import signal
    >>> old = signal.signal(signal.SIGTERM, stop.handler)
    >>> stop.wait(0.01)
    False
    >>> stop.set(); stop.wait(10.0)
    True
    >>> _ = signal.signal(signal.SIGTERM, old)
    """

    def __init__(self, slice_s: float = 0.02, orphan_grace_s: float | None = ORPHAN_GRACE_S) -> None:
        if not slice_s > 0:
            raise ValueError(f"slice_s: must be > 0, got {slice_s}")
        if orphan_grace_s is not None and not orphan_grace_s > 0:
            raise ValueError(f"orphan_grace_s: must be > 0 or None, got {orphan_grace_s}")
        self._flag = False
        self.slice_s = slice_s
        self.orphan_grace_s = orphan_grace_s
        self._parent = os.getppid()
        self._armed = False
        #: The signal that set it, if a signal did (for the exit message).
        self.signum: int | None = None

    def set(self) -> None:
        """Request the stop (one attribute store: no lock, safe anywhere)."""
        self._flag = True

    def is_set(self) -> bool:
        return self._flag

    def handler(self, signum: int, frame) -> None:  # noqa: ARG002
        """A ``signal.signal`` handler that requests the stop (and, in an orphan, arms the
        backstop: see the module docstring)."""
        self.signum = signum
        self._flag = True
        if (self.orphan_grace_s is not None and not self._armed
                and os.getppid() != self._parent and hasattr(signal, "alarm")):
            self._armed = True
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.alarm(max(1, math.ceil(self.orphan_grace_s)))

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until the stop is requested or ``timeout`` seconds pass; return :meth:`is_set`."""
        if self._flag:
            return True
        end = None if timeout is None else time.monotonic() + timeout
        while not self._flag:
            if end is None:
                time.sleep(self.slice_s)
                continue
            left = end - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, self.slice_s))
        return self._flag
