"""mascore.node: a node's log lines are in mascore.logfmt's format."""

from __future__ import annotations

import io

from mascore.logfmt import ERROR, INFO, WARN, parse
from mascore.node import Node
from mascore.status import open_status


def _lines(text: str) -> list[tuple]:
    lines = parse(text)
    assert all(ln.formatted for ln in lines), text
    return [(ln.level, ln.name, ln.text) for ln in lines]


def test_say_warn_and_error(capsys):
    out = io.StringIO()
    node = Node("agent 4", open_status(None), out)
    node.say("up (follower of 'paper-a')")
    node.say("link  in\nobs/1/4  10")
    node.warn("started 0.412 s (scenario) after the epoch")
    node.error("the router went away")
    assert _lines(out.getvalue()) == [(INFO, "agent 4", "up (follower of 'paper-a')"),
                                      (INFO, "agent 4", "link  in"),
                                      (INFO, "agent 4", "obs/1/4  10")]
    std_out, std_err = capsys.readouterr()
    assert std_out == ""
    assert _lines(std_err) == [(WARN, "agent 4", "started 0.412 s (scenario) after the epoch"),
                               (ERROR, "agent 4", "the router went away")]


def test_the_epoch_lines(tmp_path):
    out = io.StringIO()
    epoch_file = tmp_path / "epoch"
    epoch_file.write_text("1797000000000000000\n")
    with Node("monitor", open_status(None), out) as node:
        assert node.epoch(None, str(epoch_file)) == 1797000000000000000
        node.stop.set()
        assert node.epoch(None, str(tmp_path / "never")) is None
    assert _lines(out.getvalue()) == [
        (INFO, "monitor", f"ready, waiting for the epoch in {epoch_file}"),
        (INFO, "monitor", f"ready, waiting for the epoch in {tmp_path / 'never'}"),
        (INFO, "monitor", "stopped before the epoch was given")]
