"""A node's status for its supervisor: its phase in a JSON file, and a heartbeat.

Every process of a run (agent, monitor, netem, router, Rerun sink) is given
``--status FILE`` by the launcher (``agentd launch``):

- ``FILE`` holds the node's phase as one JSON object, replaced atomically on
  every change: ``{"pid", "role", "phase", "wall_ns", "phases", ...}``, where
  ``phases`` maps each phase entered so far to the wall ns it was first entered.  The phases of the node
  lifecycle are ``config`` (options and scenario read), ``listening`` (a router
  accepts sessions), ``ready`` (its session is up; waiting for the epoch),
  ``running`` (its main loop has started) and ``done``; a node that came back
  after a restart adds ``back`` (scenario seconds) to ``running``.  Readiness
  and returns are read from here, never from log text.
- ``FILE.beat`` is a 24-byte heartbeat ``(pid, count, wall_ns)``, little-endian
  uint64, in a shared memory map.  The node's *main loop* advances it (one
  ``beat()`` per tick or per pass), not a side thread: a beat proves that the
  loop makes progress, so a stopped or stuck process stops beating and the
  supervisor's watchdog notices (docs/faults.md, "Watchdog").

A beat costs a ``time_ns`` and a ``struct.pack_into`` (well under a
microsecond); the supervisor reads the 24 bytes a few times a second.
"""

from __future__ import annotations

import json
import mmap
import os
import pathlib
import struct
import time
from typing import Any

from mascore.errors import ConfigError

__all__ = ["NodeStatus", "open_status", "check_status_path", "read_status", "read_beat",
           "BEAT_SUFFIX", "STATUS_HELP"]

#: The help text of every process' ``--status FILE`` option.
STATUS_HELP = ("status file for the supervisor: the node's phase as JSON, and FILE.beat, a "
               "heartbeat its main loop advances (mascore.status); default none")

BEAT_SUFFIX = ".beat"
_BEAT = struct.Struct("<QQQ")


class NodeStatus:
    """The status file and heartbeat of this process (every method a no-op without a path).

    Parameters
    ----------
    path : str, Path or None
        The status file (``FILE``; the heartbeat is ``FILE.beat``).  None: no
        status is kept.
    role : str
        The node's role, written into the status (``agent1``, ``netem``...).
    """

    def __init__(self, path: str | pathlib.Path | None, role: str = "") -> None:
        self.path = None if path is None else pathlib.Path(path)
        self.role = role
        self.pid = os.getpid()
        self.count = 0
        self._mm: mmap.mmap | None = None
        self.fields: dict[str, Any] = {}
        self.phases: dict[str, int] = {}
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        beat = pathlib.Path(str(self.path) + BEAT_SUFFIX)
        tmp = beat.with_name(beat.name + f".{self.pid}.tmp")
        # a fresh file (a new inode) per process: a restarted node never shares the map
        # of its predecessor, and the supervisor sees the new pid at once
        with open(tmp, "wb") as f:
            f.write(_BEAT.pack(self.pid, 0, time.time_ns()))
        fd = os.open(tmp, os.O_RDWR)
        try:
            self._mm = mmap.mmap(fd, _BEAT.size)
        finally:
            os.close(fd)
        os.replace(tmp, beat)

    def beat(self) -> None:
        """One step of progress of the main loop."""
        mm = self._mm
        if mm is not None:
            self.count += 1
            _BEAT.pack_into(mm, 0, self.pid, self.count, time.time_ns())

    def phase(self, name: str, **fields: Any) -> None:
        """Enter phase ``name`` (the status file replaced atomically; also a beat)."""
        if self.path is None:
            return
        self.fields.update(fields)
        now = time.time_ns()
        self.phases.setdefault(name, now)   # when each phase was first entered
        doc = {"pid": self.pid, "role": self.role, "phase": name, "wall_ns": now,
               "phases": self.phases, **self.fields}
        tmp = self.path.with_name(self.path.name + f".{self.pid}.tmp")
        tmp.write_text(json.dumps(doc) + "\n")
        os.replace(tmp, self.path)
        self.beat()

    def close(self) -> None:
        if self._mm is not None:
            self._mm.close()
            self._mm = None


def check_status_path(path: Any, field: str = "--status") -> None:
    """Refuse (ConfigError) a ``--status`` value that cannot be a file: not a non-empty
    string or path, or an existing directory.  None (no status) passes."""
    if path is None:
        return
    if not isinstance(path, (str, pathlib.Path)) or not str(path):
        raise ConfigError(f"{field}: must be a file name, got {path!r}")
    if pathlib.Path(path).is_dir():
        raise ConfigError(f"{field}: {path} is a directory")


def open_status(path: str | pathlib.Path | None, role: str = "",
                field: str = "--status") -> NodeStatus:
    """:class:`NodeStatus` ``(path, role)``; a file that cannot be made is a ConfigError."""
    check_status_path(path, field)
    try:
        return NodeStatus(path, role)
    except OSError as e:
        raise ConfigError(f"{field}: {path}: {e.strerror or e}") from None


def read_status(path: str | pathlib.Path) -> dict | None:
    """The status document at ``path``, or None when there is none (or it is being replaced)."""
    try:
        doc = json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def read_beat(path: str | pathlib.Path) -> tuple[int, int, int] | None:
    """``(pid, count, wall_ns)`` of the heartbeat of the status file ``path``, or None."""
    try:
        with open(str(path) + BEAT_SUFFIX, "rb") as f:
            data = f.read(_BEAT.size)
    except OSError:
        return None
    if len(data) != _BEAT.size:
        return None
    return _BEAT.unpack(data)
