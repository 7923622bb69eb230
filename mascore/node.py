"""The lifecycle every process of a run shares: config, ready, epoch, running, done.

``agentd run``, ``agentd monitor`` and ``netem run`` each are a :class:`Node`::

    with Node("agent 3", status, out) as node:      # SIGINT/SIGTERM -> node.stop; "config"
        with open_bus(...) as bus:
            epoch = node.epoch(cfg.epoch_ns, cfg.epoch_file)   # "ready", then the epoch
            if epoch is None:
                return 0                            # stopped before the run began
            ...                                     # the node's set-up
            node.freeze()                           # the set-up's objects never scanned again
            node.running()                          # "running": the watchdog watches from now
            ...                                     # the main loop, beating status.beat()
    node.done()

The phases go to the node's status file (:mod:`mascore.status`), which the
supervisor reads for readiness and returns; the lines go to the node's log, in the
format of :mod:`mascore.logfmt` (``node.say``, ``node.warn``, ``node.error``).
"""

from __future__ import annotations

import gc
import signal
import sys
from typing import Any

from mascore.clock import wait_for_epoch
from mascore.logfmt import ERROR, INFO, WARN, NodeLog
from mascore.status import NodeStatus
from mascore.stop import StopRequest

__all__ = ["Node"]


class Node:
    """One process of a run (see the module docstring).

    Parameters
    ----------
    name : str
        The prefix of its log lines (``agent 3``, ``monitor``, ``netem``).
    status : NodeStatus
        Its status file and heartbeat (a no-op status without a path).
    out : file
        Its log (INFO lines; WARN and ERROR lines go to ``sys.stderr``).
    stop_slice : float or None
        :class:`mascore.stop.StopRequest`'s wait slice (None: its default).
    """

    def __init__(self, name: str, status: NodeStatus, out=sys.stdout, *,
                 stop_slice: float | None = None) -> None:
        self.name = name
        self.status = status
        self.out = out
        self.log = NodeLog(name, out)
        self.stop = StopRequest() if stop_slice is None else StopRequest(slice_s=stop_slice)
        self._old: dict = {}

    def __enter__(self) -> "Node":
        # not threading.Event: see mascore.stop
        self._old = {s: signal.signal(s, self.stop.handler) for s in (signal.SIGINT,
                                                                       signal.SIGTERM)}
        self.status.phase("config")
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def say(self, text: str = "", *, level: str = INFO) -> None:
        """A line of its log (one per line of ``text``) at ``level`` (:mod:`mascore.logfmt`)."""
        self.log(text, level)

    def warn(self, text: str) -> None:
        """A WARN line of its log, on stderr."""
        self.log(text, WARN)

    def error(self, text: str) -> None:
        """An ERROR line of its log, on stderr."""
        self.log(text, ERROR)

    def epoch(self, epoch_ns: int | None, epoch_file: str | None, *,
              name_file: bool = True) -> int | None:
        """Ready: the epoch given, or the one written to ``epoch_file`` (a start barrier);
        None when stopped before it was given (then the node is done)."""
        self.status.phase("ready")
        if epoch_ns is not None:
            return int(epoch_ns)
        self.say("ready, waiting for the epoch" + (f" in {epoch_file}" if name_file else ""))
        got = wait_for_epoch(epoch_file, self.stop, beat=self.status.beat)
        if got is None:
            self.say("stopped before the epoch was given")
            self.status.phase("done")
        return got

    @staticmethod
    def freeze() -> None:
        """The set-up's objects (modules, Zenoh, the scenario) are never scanned again: a
        full collection of them held the GIL for ~6 ms, a late tick or release each time."""
        gc.collect()
        gc.freeze()

    def running(self, **fields: Any) -> None:
        """Its main loop starts: from now on the watchdog expects its heartbeat."""
        self.status.phase("running", **fields)

    def done(self) -> None:
        self.status.phase("done")
