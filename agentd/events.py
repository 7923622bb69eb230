"""The supervisor's event log, followed by the monitor.

The supervisor (:mod:`agentd.control.supervisor`, run by ``agentd launch``)
appends one JSON object per line to ``RUN_DIR/events.jsonl`` for every start,
exit, scheduled restart, restart, give-up, fault (a scheduled kill, or a crash
nobody planned), hang, watchdog kill and return of a process::

    {"t": 41.25, "wall_ns": 1765..., "event": "exit", "role": "agent3", "pid": 4242,
     "how": "signal KILL", "rc": 137}

(``t`` is scenario seconds, ``null`` before the epoch was fixed).  It also keeps
``RUN_DIR/faults.json``, every outage of a process as executed, which
:func:`agentd.recovery.read_executed` reads.  A line that is not a JSON
object is counted and skipped; a half-written last line is read once it is
complete.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["EventLog"]


class EventLog:
    """Follows an append-only JSON-lines file: :meth:`poll` returns the new complete lines."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.offset = 0
        self.bad = 0
        self._rest = b""

    def poll(self) -> list[dict]:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self.offset)
                chunk = fh.read()
        except FileNotFoundError:
            return []
        self.offset += len(chunk)
        data = self._rest + chunk
        lines = data.split(b"\n")
        self._rest = lines.pop()            # b"" after a final newline
        out = []
        for line in lines:
            if not line.strip():
                continue
            try:
                ev = json.loads(line)
            except (ValueError, UnicodeDecodeError):
                self.bad += 1
                continue
            if isinstance(ev, dict):
                out.append(ev)
            else:
                self.bad += 1
        return out
