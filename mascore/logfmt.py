"""The one line format of a run's long-running processes, and its parser.

The agents (``agentd run``), the monitor, netem, the router and the viewer sink write
every line of their logs (``RUN/logs/<role>.log`` under the launcher) as::

    2026-12-22T05:01:02.345Z INFO  agent 1: up (follower of 'paper-a', run r1, ...)
    2026-12-22T05:01:09.871Z WARN  agent 1: started 0.412 s (scenario) after the epoch: ...

- the wall-clock time in UTC, ISO 8601 with milliseconds and ``Z``;
- one space, the level (``DEBUG``, ``INFO``, ``WARN``, ``ERROR``) left-aligned in 5
  characters, one space;
- the node's name (``agent 3``, ``monitor``, ``netem``, ``router``, ``viewer``; no colon), a
  colon and one space;
- the text.

A text of several lines (netem's table of link counters, a logged exception's traceback)
gives one line per line, each with the same time, level and name (an empty text: the line
ends with the colon and its space). A node's WARN and ERROR lines go to its stderr, the others
to its stdout, and Python ``logging`` to its stderr: the launcher sends both to the log.

:class:`NodeLog` writes lines; :func:`configure` sends the process's Python ``logging``
(and ``warnings``) through the same format; :func:`parse_line` reads a line back. Some
lines of a log are not in the format: Zenoh's own (Rust) log lines, the traceback of a
crash, the one-line error of a refused start (``agentd run: --agent: ...``, exit 2).
:func:`parse_line` returns those whole, as the text of a :class:`LogLine` without time,
level or name.
"""

from __future__ import annotations

import logging
import re
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import NamedTuple, TextIO

__all__ = ["DEBUG", "INFO", "WARN", "ERROR", "LEVELS", "stamp", "format_line", "LogLine",
           "parse_line", "parse", "read_log", "node_lines", "NodeLog", "Formatter",
           "configure"]

DEBUG, INFO, WARN, ERROR = "DEBUG", "INFO", "WARN", "ERROR"
LEVELS = (DEBUG, INFO, WARN, ERROR)
#: The levels that go to stderr.
_TO_STDERR = frozenset((WARN, ERROR))

_LINE = re.compile(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3})Z "
                   r"(DEBUG|INFO |WARN |ERROR) ([^:\r\n]+):(?: (.*))?")


def stamp(t_ns: int | None = None) -> str:
    """``2026-12-22T05:01:02.345Z``: wall ns ``t_ns`` (default now) in UTC, milliseconds cut."""
    s, ns = divmod(time.time_ns() if t_ns is None else int(t_ns), 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(s)) + f".{ns // 1_000_000:03d}Z"


def format_line(level: str, name: str, text: str, t_ns: int | None = None) -> str:
    """The line(s) of ``text`` said by node ``name`` at ``level`` (at wall ns ``t_ns``,
    default now): one line per line of ``text``, joined by newlines, no newline at the end."""
    if level not in LEVELS:
        raise ValueError(f"level: expected one of {', '.join(LEVELS)}, got {level!r}")
    if not name or ":" in name or "\n" in name:
        raise ValueError(f"name: expected a non-empty name without ':', got {name!r}")
    head = f"{stamp(t_ns)} {level:<5} {name}: "
    return "\n".join(head + part for part in (text.splitlines() or [""]))


class LogLine(NamedTuple):
    """One line of a log: its time, level and node name (None, None, None for a line not
    in the format) and its text (the whole line, then)."""

    time: datetime | None
    level: str | None
    name: str | None
    text: str

    @property
    def formatted(self) -> bool:
        """Is the line in the format?"""
        return self.level is not None

    @property
    def plain(self) -> str:
        """``name: text`` (what the node said, without time and level); the line itself when
        it is not in the format."""
        return f"{self.name}: {self.text}" if self.level is not None else self.text


def parse_line(line: str) -> LogLine:
    """``line`` (its newline stripped) as a :class:`LogLine`; never raises: a line not in the
    format (or with an impossible date) comes back whole as the text."""
    line = line.rstrip("\r\n")
    m = _LINE.fullmatch(line)
    if m is not None:
        try:
            t = datetime.strptime(m.group(1), "%Y-%m-%dT%H:%M:%S.%f").replace(
                tzinfo=timezone.utc)
        except ValueError:
            pass
        else:
            return LogLine(t, m.group(2).rstrip(), m.group(3), m.group(4) or "")
    return LogLine(None, None, None, line)


def parse(text: str) -> list[LogLine]:
    """Every line of ``text`` (a log's contents), parsed."""
    return [parse_line(ln) for ln in text.splitlines()]


def read_log(path: str | Path) -> list[LogLine]:
    """Every line of the log at ``path``, parsed ([] when there is no such file)."""
    try:
        return parse(Path(path).read_text(errors="replace"))
    except FileNotFoundError:
        return []


def node_lines(text: str, name: str | None = None) -> list[str]:
    """``name: text`` of every line of ``text`` in the format (of node ``name`` only, when
    given): what the nodes said, without times and levels; other lines are left out."""
    return [ln.plain for ln in parse(text) if ln.formatted and (name is None or ln.name == name)]


class NodeLog:
    """The lines of one node: ``log(text)``, ``log.warn(text)``, ``log.error(text)``.

    Parameters
    ----------
    name : str
        The node's name in its lines.
    out, err : file, optional
        Where INFO and DEBUG lines go (default: ``sys.stdout`` when written), and WARN and
        ERROR lines (default: ``sys.stderr``); every line is flushed.
    """

    def __init__(self, name: str, out: TextIO | None = None, err: TextIO | None = None) -> None:
        format_line(INFO, name, "", 0)          # a bad name is refused here, not at the first line
        self.name = name
        self.out = out
        self.err = err

    def __call__(self, text: str = "", level: str = INFO) -> None:
        line = format_line(level, self.name, text)
        if level in _TO_STDERR:
            f = self.err if self.err is not None else sys.stderr
        else:
            f = self.out if self.out is not None else sys.stdout
        print(line, file=f, flush=True)

    def info(self, text: str = "") -> None:
        self(text, INFO)

    def warn(self, text: str) -> None:
        self(text, WARN)

    def error(self, text: str) -> None:
        self(text, ERROR)


def _level_of(levelno: int) -> str:
    if levelno >= logging.ERROR:
        return ERROR
    if levelno >= logging.WARNING:
        return WARN
    if levelno >= logging.INFO:
        return INFO
    return DEBUG


class Formatter(logging.Formatter):
    """Python ``logging`` records as lines of node ``name`` (the record's time; WARNING is
    WARN, CRITICAL is ERROR; an exception's traceback as lines of the same level)."""

    def __init__(self, name: str) -> None:
        super().__init__()
        format_line(INFO, name, "", 0)
        self.node = name

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.exc_info and not record.exc_text:
            record.exc_text = self.formatException(record.exc_info)
        if record.exc_text:
            text = f"{text}\n{record.exc_text}"
        if record.stack_info:
            text = f"{text}\n{self.formatStack(record.stack_info)}"
        return format_line(_level_of(record.levelno), self.node, text,
                           round(record.created * 1e9))


class _Handler(logging.StreamHandler):
    """The handler :func:`configure` installs (so that a second call replaces it)."""


#: The project's packages: their loggers log at :func:`configure`'s ``level``; others'
#: (libraries) at WARNING and above only.
PROJECT_LOGGERS = ("mascore", "scenario", "design", "netem", "agentd")


def configure(name: str, level: int = logging.INFO, stream: TextIO | None = None) -> logging.Handler:
    """Send this process's Python ``logging`` through the format, as node ``name``.

    One handler on the root logger (replacing the one an earlier call installed), writing
    to ``stream`` (default: ``sys.stderr``); the project's loggers at ``level``, every other
    logger at WARNING and above; ``warnings.warn`` captured (WARN lines). For a node's
    entry point (``agentd run``, ``agentd monitor``, ``agentd router``, ``agentd viewer``,
    ``netem run``). Returns the handler.
    """
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, _Handler):
            root.removeHandler(h)
    handler = _Handler(stream if stream is not None else sys.stderr)
    handler.setFormatter(Formatter(name))
    root.addHandler(handler)
    root.setLevel(logging.WARNING)
    for p in PROJECT_LOGGERS:
        logging.getLogger(p).setLevel(level)
    logging.captureWarnings(True)
    return handler
