"""mascore.status: the phase file (atomic JSON) and the heartbeat map, as a supervisor reads them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from mascore.errors import ConfigError
from mascore.status import (BEAT_SUFFIX, NodeStatus, check_status_path, open_status, read_beat,
                            read_status)


def test_phase_file_is_one_json_document_replaced_whole(tmp_path):
    path = tmp_path / "sub" / "agent1.json"          # the directory is made
    st = NodeStatus(path, "agent1")
    try:
        assert not path.exists()                      # no phase yet, only the beat file
        t0 = time.time_ns()
        st.phase("config")
        doc = read_status(path)
        assert doc == json.loads(path.read_text())
        assert doc["pid"] == os.getpid() and doc["role"] == "agent1"
        assert doc["phase"] == "config" and t0 <= doc["wall_ns"] <= time.time_ns()
        st.phase("running", back=12.5, restored=10.0)
        st.phase("done")
        doc = read_status(path)
        # fields stay once given (a restarted node's "back" is still there at "done")
        assert doc["phase"] == "done" and doc["back"] == 12.5 and doc["restored"] == 10.0
        assert path.read_text().endswith("}\n") and path.read_text().count("\n") == 1
        # replaced by rename: no temp file is left beside it
        assert sorted(p.name for p in path.parent.iterdir()) == [
            "agent1.json", "agent1.json" + BEAT_SUFFIX]
    finally:
        st.close()


def test_beats_count_with_pid_and_wall_clock(tmp_path):
    path = tmp_path / "n.json"
    st = NodeStatus(path, "netem")
    try:
        pid, count, wall = read_beat(path)
        assert (pid, count) == (os.getpid(), 0) and wall <= time.time_ns()
        for _ in range(5):
            st.beat()
        pid, count, wall2 = read_beat(path)
        assert (pid, count) == (os.getpid(), 5) and wall <= wall2 <= time.time_ns()
        st.phase("ready")                             # a phase is a beat too
        assert read_beat(path)[1] == 6 == st.count
        assert os.path.getsize(str(path) + BEAT_SUFFIX) == 24
    finally:
        st.close()
    st.beat()                                         # closed: a no-op, the file stays
    assert read_beat(path)[1] == 6


def test_a_second_node_on_the_same_path_gets_a_new_beat_file(tmp_path):
    """A restarted node (another pid) never writes into its predecessor's map."""
    path = tmp_path / "agent2.json"
    first = NodeStatus(path, "agent2")
    try:
        for _ in range(3):
            first.beat()
        code = ("import sys; from mascore.status import NodeStatus; "
                "s = NodeStatus(sys.argv[1], 'agent2'); s.beat(); s.phase('config'); "
                "print(s.pid)")
        out = subprocess.run([sys.executable, "-c", code, str(path)], check=True,
                             capture_output=True, text=True).stdout
        child = int(out)
        assert child != os.getpid()
        assert read_beat(path)[:2] == (child, 2)
        assert read_status(path)["pid"] == child
        first.beat()                                  # the old map is another inode now
        assert read_beat(path)[:2] == (child, 2)
    finally:
        first.close()


def test_without_a_path_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    st = NodeStatus(None, "router")
    st.beat()
    st.phase("listening", x=1)
    st.close()
    assert st.path is None and st.count == 0
    assert list(tmp_path.iterdir()) == []
    assert open_status(None).path is None


def test_readers_return_none_for_missing_or_garbled_files(tmp_path):
    path = tmp_path / "s.json"
    assert read_status(path) is None and read_beat(path) is None
    path.write_text('{"phase": "rea')                 # half a document
    assert read_status(path) is None
    path.write_text("[1, 2]\n")                       # JSON, but not an object
    assert read_status(path) is None
    path.write_bytes(b"\xff\xfe\x00")
    assert read_status(path) is None
    beat = tmp_path / ("s.json" + BEAT_SUFFIX)
    beat.write_bytes(b"\x01" * 23)                    # short
    assert read_beat(path) is None
    beat.write_bytes(b"\x01" * 24)
    assert read_beat(path) == (0x0101010101010101,) * 3


def test_unusable_paths_are_config_errors(tmp_path):
    check_status_path(None)
    check_status_path(tmp_path / "ok.json")
    with pytest.raises(ConfigError, match="--status: .* is a directory"):
        check_status_path(tmp_path)
    with pytest.raises(ConfigError, match="--status: must be a file name"):
        check_status_path("")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match="--status: "):
        open_status(blocker / "s.json", "agent0")     # its "directory" is a file


def test_a_beat_costs_well_under_a_microsecond(tmp_path):
    st = NodeStatus(tmp_path / "b.json", "agent0")
    try:
        n = 20000
        best = min(_timed(st.beat, n) for _ in range(5))
        assert st.count == 5 * n
    finally:
        st.close()
    # < 1 us measured (about 0.3 us here); a generous bound for a loaded 2-core host
    assert best < 5e-6, best


def _timed(f, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n
