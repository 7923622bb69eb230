"""A real ``agentd run`` follower over a real Zenoh router on loopback: it checkpoints,
is killed with SIGKILL, is started again with the same run and epoch, restores its
checkpoint, catches up and says so in one line, then runs to the end."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agentd.checkpoint import decode
from mascore.logfmt import node_lines, parse_line
from mascore.status import read_beat, read_status
from agentd_testlib import PAPER_A, paper_gains_record
from scenario import load_scenario

AGENTD = str(Path(sys.executable).with_name("agentd"))
REJOIN = re.compile(r"^agent 3: restored checkpoint t=(\d+\.\d{3}) \(scenario s\), "
                    r"rejoined at t=(\d+\.\d{3})$")
SCALE = 20.0            # dt = 20 / 200 = 0.1 scenario s per tick


@pytest.fixture()
def router():
    from mascore.bus import open_router

    ep = f"tcp/127.0.0.1:{20000 + (os.getpid() * 7 + 13) % 20000}"
    r = open_router([ep])
    yield ep
    r.close()


def _agentd(*args):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONFAULTHANDLER="1")
    return subprocess.Popen([AGENTD, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def _stop(p) -> None:
    if p.poll() is None:
        p.kill()
        p.wait()


class ReferenceWrites(threading.Thread):
    """The floor of a checkpoint write: the same I/O done plainly (write ``size`` bytes
    to a temp file, fsync it, keep the old file as .prev, rename, fsync the directory)
    every 0.1 s beside the agent's own writes, on the same file system at the same
    moments."""

    def __init__(self, directory: Path, size: int) -> None:
        super().__init__(daemon=True)
        self.dir, self.data = directory, os.urandom(size)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ns: list[int] = []
        self.done = threading.Event()

    def run(self) -> None:
        cur, prev, tmp = self.dir / "ref", self.dir / "ref.prev", self.dir / ".ref.tmp"
        while not self.done.wait(0.1):
            t0 = time.perf_counter_ns()
            with open(tmp, "wb") as f:
                f.write(self.data)
                f.flush()
                os.fsync(f.fileno())
            if cur.exists():
                os.replace(cur, prev)
            os.replace(tmp, cur)
            fd = os.open(self.dir, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            self.ns.append(time.perf_counter_ns() - t0)

    def median_ms(self) -> float:
        return sorted(self.ns)[len(self.ns) // 2] / 1e6


def _run_then_kill(args, tmp_path: Path, epoch_file: Path, watch: Path, t_min: float):
    """Start the agent, give it the epoch, SIGKILL it once ``watch`` holds a checkpoint
    of scenario time >= ``t_min``; returns (epoch ns, scenario time of the kill, stdout)."""
    first = _agentd(*args)
    try:
        assert "ready, waiting for the epoch" in first.stdout.readline()
        epoch = time.time_ns() + 200_000_000
        (tmp_path / "e.tmp").write_text(f"{epoch}\n")
        os.replace(tmp_path / "e.tmp", epoch_file)
        deadline = time.time() + 30
        while time.time() < deadline:
            try:
                if decode(watch.read_bytes()).t >= t_min:
                    break
            except (FileNotFoundError, ValueError):   # not yet, or between the renames
                pass
            time.sleep(0.02)
        t_kill = (time.time_ns() - epoch) * SCALE / 1e9
        first.send_signal(signal.SIGKILL)
        out, _ = first.communicate(timeout=10)
    finally:
        _stop(first)
    assert first.returncode == -signal.SIGKILL
    return epoch, t_kill, out


@pytest.mark.multiprocess
@pytest.mark.slow
def test_a_killed_follower_restores_its_checkpoint_and_rejoins(router, tmp_path):
    """Checked (the write cost) by breaking CheckpointWriter to sleep 30 ms in each
    timed write: it fails."""
    from design.gains import save_gains

    scn = load_scenario(PAPER_A)
    gains = tmp_path / "gains.json"
    save_gains(paper_gains_record(scn), gains)
    ckdir, epoch_file, stats = tmp_path / "ck", tmp_path / "epoch", tmp_path / "stats.json"
    status = tmp_path / "agent3.json"
    args = ["run", str(PAPER_A), "--agent", "3", "--gains", str(gains), "--run-id",
            f"k{os.getpid()}", "--epoch-file", str(epoch_file), "--time-scale", str(SCALE),
            "--connect", router, "--checkpoint-dir", str(ckdir), "--stats", str(stats),
            "--duration", "120", "--status", str(status)]
    ck = ckdir / "agent3.ckpt"
    epoch, t_kill, out1 = _run_then_kill(args, tmp_path, epoch_file, ck, 10.0)
    assert not any(REJOIN.match(line) for line in node_lines(out1))
    t_file = decode(ck.read_bytes()).t
    assert 10.0 <= t_file <= t_kill + 0.1       # (a tick may start between the two)
    time.sleep(0.3)                             # 6 s scenario away (plus the restart)
    ref = ReferenceWrites(tmp_path / "ref", len(ck.read_bytes()))
    second = _agentd(*args)
    ref.start()
    try:
        out, err = second.communicate(timeout=60)
    finally:
        ref.done.set()
        _stop(second)
    ref.join(10)
    assert second.returncode == 0, err
    lines = [m for m in map(REJOIN.match, node_lines(out)) if m]
    assert len(lines) == 1, out
    t_ck, t_back = float(lines[0][1]), float(lines[0][2])
    assert t_ck == pytest.approx(t_file, abs=1e-3) and t_back > t_kill + 6.0, (t_ck, t_back)
    assert "refused" not in err and "after the epoch" not in err, err
    s = json.loads(stats.read_text())
    assert s["restored_from"] == pytest.approx(t_ck, abs=1e-3)
    assert s["rejoined_at"] == pytest.approx(t_back, abs=1e-3)
    assert s["ticks"] == 1200 and s["restores"] == 1
    # publish every 2 ticks: the sequence numbers of the ticks away are skipped
    assert abs(s["seq_skipped"]["obs"] - s["catch_up_ticks"] / 2) <= 1
    assert s["catch_up_ticks"] == round((t_back - t_ck) * 10)
    assert s["checkpoints"]["written"] > 0 and s["checkpoints"]["errors"] == 0
    # the agent's writes cost about what the same I/O costs done plainly meanwhile:
    # within 10 times its median (taken as at least 1 ms), whatever the disk
    assert len(ref.ns) >= 10, ref.ns
    p50, floor = s["checkpoints"]["write_ms"]["p50"], ref.median_ms()
    assert p50 < 10 * max(floor, 1.0), (p50, floor)
    # the second process went on writing checkpoints: the file is from near its end
    assert decode(ck.read_bytes()).t >= 110.0
    # its status (mascore.status): back and restored as in the line, a beat per tick
    # stepped (caught up or live) from its own pid
    doc = read_status(status)
    assert doc["phase"] == "done" and doc["pid"] == second.pid, doc
    assert doc["back"] == pytest.approx(t_back, abs=1e-3)
    assert doc["restored"] == pytest.approx(t_ck, abs=1e-3)
    pid, count, _ = read_beat(status)
    assert pid == second.pid and count >= 1200 - round(t_ck * 10), count


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.parametrize("spoil", ["truncated", "garbage"])
def test_a_spoilt_checkpoint_leaves_the_restarted_agent_on_the_previous_one(router, tmp_path,
                                                                            spoil):
    """The real process killed, its newest checkpoint truncated or overwritten with
    garbage: the restarted agent says so in one line and restores ``.prev``."""
    from design.gains import save_gains

    scn = load_scenario(PAPER_A)
    gains = tmp_path / "gains.json"
    save_gains(paper_gains_record(scn), gains)
    ckdir, epoch_file = tmp_path / "ck", tmp_path / "epoch"
    args = ["run", str(PAPER_A), "--agent", "3", "--gains", str(gains), "--run-id",
            f"s{os.getpid()}", "--epoch-file", str(epoch_file), "--time-scale", str(SCALE),
            "--connect", router, "--checkpoint-dir", str(ckdir), "--duration", "60"]
    ck, prev = ckdir / "agent3.ckpt", ckdir / "agent3.ckpt.prev"
    _run_then_kill(args, tmp_path, epoch_file, prev, 5.0)
    t_prev = decode(prev.read_bytes()).t
    data = ck.read_bytes()
    ck.write_bytes(data[: len(data) // 2] if spoil == "truncated" else os.urandom(len(data)))
    second = _agentd(*args)
    try:
        out, err = second.communicate(timeout=60)
    finally:
        _stop(second)
    assert second.returncode == 0, err
    refused = [ln for ln in (out + err).splitlines() if "refused" in ln]
    assert len(refused) == 1 and str(ck) in refused[0], out + err
    assert parse_line(refused[0])[1:3] == ("WARN", "agent 3"), refused
    lines = [m for m in map(REJOIN.match, node_lines(out)) if m]
    assert len(lines) == 1, out
    assert float(lines[0][1]) == pytest.approx(t_prev, abs=1e-3)
