"""The supervisor's files, read by the monitor: the event log and the executed faults.

``deploy/supervise.sh`` appends one JSON object per line to
``RUN_DIR/events.jsonl`` for every start, exit, scheduled restart, restart,
give-up, fault and return of a process::

    {"t": 41.25, "wall_ns": 1765..., "event": "exit", "role": "agent3", "pid": 4242,
     "how": "signal KILL", "rc": 137}

(``t`` is scenario seconds, ``null`` before the epoch was fixed), and keeps
``RUN_DIR/faults.json``, the kill faults as executed::

    [{"index": 0, "kind": "kill", "target": "agent3", "at": 120.05, "back": 131.2}]

(``back`` null while the process is not back).  A line that is not a JSON
object is counted and skipped; a half-written last line is read once it is
complete.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mascore.errors import ConfigError

__all__ = ["EventLog", "read_executed"]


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


def read_executed(path: str | Path | None) -> list[dict]:
    """The executed kill faults of ``faults.json`` (``[]`` without a file).

    Raises
    ------
    ConfigError
        One line naming the file and the entry, when it is not a list of
        ``{"index": int, "at": number, "back": number or null}``.
    """
    if path is None:
        return []
    p = Path(path)
    if not p.exists():
        return []
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not JSON ({exc})") from None
    if not isinstance(data, list):
        raise ConfigError(f"{p}: expected a list of executed faults")
    for k, e in enumerate(data):
        if not isinstance(e, dict):
            raise ConfigError(f"{p}[{k}]: expected an object")
        idx, at, back = e.get("index"), e.get("at"), e.get("back")
        if isinstance(idx, bool) or not isinstance(idx, int) or idx < 0:
            raise ConfigError(f"{p}[{k}].index: expected a fault index, got {idx!r}")
        for name, v, nullable in (("at", at, False), ("back", back, True)):
            if v is None and nullable:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{p}[{k}].{name}: expected scenario seconds, got {v!r}")
    return data
