"""mascore.logfmt: the log line format of a run's processes, and its parser."""

from __future__ import annotations

import io
import logging
import re
import time
import warnings
from datetime import datetime, timezone

import pytest

from mascore import logfmt
from mascore.logfmt import (ERROR, INFO, LEVELS, WARN, LogLine, NodeLog, configure, format_line,
                            node_lines, parse, parse_line, read_log, stamp)

#: 2026-12-22T05:01:02.345678901Z in wall ns
T_NS = int(datetime(2026, 12, 22, 5, 1, 2, tzinfo=timezone.utc).timestamp()) * 10**9 + 345_678_901
T = datetime(2026, 12, 22, 5, 1, 2, 345_000, tzinfo=timezone.utc)
#: the format, as docs/deploy.md gives it
SHAPE = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z (DEBUG|INFO |WARN |ERROR) [^:]+: .*")


def test_stamp_is_utc_iso_8601_with_milliseconds_cut():
    assert stamp(T_NS) == "2026-12-22T05:01:02.345Z"
    assert stamp(T_NS - 345_678_901 + 999_999_999) == "2026-12-22T05:01:02.999Z"   # not rounded up
    assert stamp(0) == "1970-01-01T00:00:00.000Z"
    before = time.time_ns()
    now = parse_line(format_line(INFO, "x", "now")).time
    assert before // 10**6 - 1 <= now.timestamp() * 1000 <= time.time_ns() // 10**6 + 1


def test_the_line():
    assert format_line(INFO, "agent 1", "up (leader of 'paper-a', run r1)", T_NS) == \
        "2026-12-22T05:01:02.345Z INFO  agent 1: up (leader of 'paper-a', run r1)"
    assert [format_line(lv, "netem", "x", T_NS)[24:] for lv in LEVELS] == [
        " DEBUG netem: x", " INFO  netem: x", " WARN  netem: x", " ERROR netem: x"]
    assert all(SHAPE.fullmatch(format_line(lv, "monitor", "t=1.0 s: 1: |e_y| 0.2")) for lv in LEVELS)


def test_every_line_of_a_text_gets_the_prefix():
    text = "link  in  out\n----\nobs/1/2  10  10"
    lines = format_line(WARN, "netem", text, T_NS).split("\n")
    assert lines == [f"2026-12-22T05:01:02.345Z WARN  netem: {t}" for t in text.splitlines()]
    assert format_line(INFO, "viewer", "", T_NS) == "2026-12-22T05:01:02.345Z INFO  viewer: "


@pytest.mark.parametrize("level, name", [("WARNING", "x"), ("info", "x"), (INFO, ""),
                                         (INFO, "a: b"), (INFO, "a\nb")])
def test_a_bad_level_or_name_is_refused(level, name):
    with pytest.raises(ValueError):
        format_line(level, name, "text")
    if level == INFO:
        with pytest.raises(ValueError):
            NodeLog(name)


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("name, text", [
    ("agent 12", "up (follower of 'paper-a', run r1, in-links ['obs/0/12'])"),
    ("monitor", "t=12.0 s: 1: |e_y| 0.0123 |e_xi| 0.004; 2: |e_y| 0.01"),   # ': ' in the text
    ("netem", ""),
    ("router", "  indented: kept as it is  "),
])
def test_parse_line_gives_back_what_was_formatted(level, name, text):
    line = format_line(level, name, text, T_NS)
    got = parse_line(line)
    assert got == LogLine(T, level, name, text)
    assert got.formatted and got.plain == f"{name}: {text}"
    assert parse_line(line + "\n") == got and parse_line(line + "\r\n") == got
    assert got.time.tzinfo == timezone.utc


def test_a_line_whose_trailing_space_was_stripped_still_parses():
    assert parse_line("2026-12-22T05:01:02.345Z INFO  viewer:") == LogLine(T, INFO, "viewer", "")


@pytest.mark.parametrize("line", [
    # a Rust panic and Zenoh's own log line (microseconds, two spaces, a module path)
    "thread 'rx-2' panicked at io/zenoh-transport/src/unicast/link.rs:281:17:",
    "2026-12-22T05:01:02.345678Z  WARN ThreadId(07) zenoh_transport::unicast: closed: peer",
    # a crash's traceback
    "Traceback (most recent call last):",
    '  File "/work/agentd/daemon.py", line 301, in _main',
    "ZeroDivisionError: division by zero",
    # the line of before the format, a refused option's one-line error, an empty line
    "agent 1: up (leader of 'paper-a')",
    "agentd run: --agent: 7 is not in scenario 'paper-a'",
    "",
    # almost the format: another level, no colon, a second space less, an impossible date
    "2026-12-22T05:01:02.345Z NOTICE agent 1: up",
    "2026-12-22T05:01:02.345Z INFO  agent 1 up",
    "2026-12-22T05:01:02.345Z INFO agent 1: up",
    "2026-12-22T05:01:02.345 INFO  agent 1: up",
    "2026-13-45T25:61:02.345Z INFO  agent 1: up",
    # bytes no decoder would make sense of
    "\x00\x1b[31m\ufffd\ufffd",
])
def test_a_line_not_in_the_format_comes_back_whole(line):
    got = parse_line(line)
    assert got == LogLine(None, None, None, line)
    assert not got.formatted and got.plain == line


def test_parse_and_node_lines_of_a_mixed_log(tmp_path):
    text = "\n".join([
        format_line(INFO, "agent 3", "ready, waiting for the epoch in /r/epoch", T_NS),
        "2026-12-22T05:01:02.400123Z  WARN zenoh::net::routing: something Rust said",
        format_line(WARN, "agent 3", "started 0.412 s (scenario) after the epoch", T_NS),
        format_line(ERROR, "agent 3", "handling a message failed\nTraceback (most recent "
                    "call last):\nKeyError: 'y'", T_NS),
        "Fatal Python error: Segmentation fault",
        format_line(INFO, "netem", "serving at t=0.002 (scenario s)", T_NS),
    ]) + "\n"
    lines = parse(text)
    assert [ln.level for ln in lines] == [INFO, None, WARN, ERROR, ERROR, ERROR, None, INFO]
    assert lines[1].text.startswith("2026-12-22T05:01:02.400123Z  WARN zenoh")
    assert node_lines(text) == [
        "agent 3: ready, waiting for the epoch in /r/epoch",
        "agent 3: started 0.412 s (scenario) after the epoch",
        "agent 3: handling a message failed",
        "agent 3: Traceback (most recent call last):",
        "agent 3: KeyError: 'y'",
        "netem: serving at t=0.002 (scenario s)"]
    assert node_lines(text, "netem") == ["netem: serving at t=0.002 (scenario s)"]
    f = tmp_path / "agent3.log"
    f.write_bytes(text.encode() + b"\xff\xfe cut\n")      # a line cut by a kill, not UTF-8
    assert read_log(f)[:-1] == lines and read_log(f)[-1].level is None
    assert read_log(tmp_path / "none.log") == []


def test_node_log_sends_warnings_and_errors_to_stderr():
    out, err = io.StringIO(), io.StringIO()
    say = NodeLog("agent 2", out, err)
    say("up (x)")
    say.info("info")
    say.warn("--rt-priority 50: not applied")
    say.error("the bus is gone")
    say("debug", logfmt.DEBUG)
    assert [(ln.level, ln.name, ln.text) for ln in parse(out.getvalue())] == [
        (INFO, "agent 2", "up (x)"), (INFO, "agent 2", "info"), ("DEBUG", "agent 2", "debug")]
    assert [(ln.level, ln.text) for ln in parse(err.getvalue())] == [
        (WARN, "--rt-priority 50: not applied"), (ERROR, "the bus is gone")]


def test_node_log_defaults_to_the_streams_of_the_moment(capsys):
    NodeLog("viewer")("ready")
    NodeLog("viewer").warn("untested environment")
    out, err = capsys.readouterr()
    assert node_lines(out) == ["viewer: ready"]
    assert parse_line(err.strip())[1:] == (WARN, "viewer", "untested environment")


@pytest.fixture()
def logging_state():
    """configure() changes the process's logging: put it back."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    levels = {p: logging.getLogger(p).level for p in logfmt.PROJECT_LOGGERS}
    yield
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
    root.setLevel(level)
    for p, lv in levels.items():
        logging.getLogger(p).setLevel(lv)
    logging.captureWarnings(False)


def test_configure_routes_logging_and_warnings_through_the_format(logging_state):
    buf = io.StringIO()
    configure("agent 3", stream=buf)
    log = logging.getLogger("agentd.runtime")
    log.info("restored %s", "checkpoint")
    log.warning("publish on %s failed: %s", "mas/r1/raw/obs/3", "closed")
    try:
        {}["y"]
    except KeyError:
        log.exception("handling a message on %s failed", "mas/r1/tel/3")
    logging.getLogger("mascore.bus").critical("gone")
    logging.getLogger("some.library").info("chatter")       # libraries: WARNING and above
    logging.getLogger("some.library").warning("a library's warning")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.warn("careful", RuntimeWarning)
    lines = parse(buf.getvalue())
    assert all(ln.formatted and ln.name == "agent 3" for ln in lines), buf.getvalue()
    got = [(ln.level, ln.text) for ln in lines]
    assert got[:3] == [(INFO, "restored checkpoint"),
                       (WARN, "publish on mas/r1/raw/obs/3 failed: closed"),
                       (ERROR, "handling a message on mas/r1/tel/3 failed")]
    tb = [t for lv, t in got[3:] if lv == ERROR]
    assert tb[0] == "Traceback (most recent call last):" and tb[-2:] == ["KeyError: 'y'", "gone"]
    rest = [(lv, t) for lv, t in got if lv == WARN][1:]
    assert rest[0] == (WARN, "a library's warning")
    assert rest[1][1].endswith("RuntimeWarning: careful"), rest
    assert "chatter" not in buf.getvalue()


def test_configure_twice_replaces_its_handler_and_takes_the_level(logging_state):
    first, second = io.StringIO(), io.StringIO()
    configure("netem", stream=first)
    configure("netem", logging.WARNING, stream=second)
    logging.getLogger("netem.proxy").info("link obs/1/2: profile now constant 0.1")
    logging.getLogger("netem.proxy").warning("final stats not published: closed")
    assert first.getvalue() == ""
    assert node_lines(second.getvalue()) == ["netem: final stats not published: closed"]
