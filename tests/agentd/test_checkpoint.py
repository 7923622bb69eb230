"""Checkpoints: the format (bit-exact round trip, every refusal), the atomic write, the
loader's fall-back to ``.prev``, the writer thread, and the restored runtime's catch-up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agentd import checkpoint as ckp
from agentd.checkpoint import (CheckpointError, CheckpointWriter, Identity, check_identity,
                               checkpoint_paths, decode, encode, load_checkpoint,
                               write_checkpoint)
from agentd.model import build_agent
from agentd.recovery import catch_up
from agentd.runtime import AgentRuntime
from agentd_testlib import PAPER_A, FakeWall, agent_wiring, env, paper_gains_a
from scenario import load_scenario
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock

DT_NS = 50_000_000
DT = DT_NS * 1e-9
EPOCH = 7_000_000_000_000


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


@pytest.fixture(scope="module")
def model(scn):
    return build_agent(scn, 2, paper_gains_a(), DT)


def ident(scn, **kw) -> Identity:
    base = dict(run="r1", epoch_ns=EPOCH, agent=2, scenario=scn.hash, dt_ns=DT_NS)
    base.update(kw)
    return Identity(**base)


def fed(model, ticks: int):
    """Agent 2 after ``ticks`` ticks with samples on both in-links and commands, one of
    them a duplicate (counted stale), so that every part of the state is non-trivial."""
    st = model.initial_state()
    for k in range(ticks):
        t = k * DT_NS * 1e-9
        box = []
        if k >= 3:
            box = [env("obs", 1, t - 0.1, [0.1 * k, -0.2]), env("obs", 3, t - 0.15, [0.3, 0.01 * k]),
                   env("act", 2, t - 0.05, [0.01 * k, -0.02]), env("obs", 1, t - 0.1, [9.0, 9.0])]
        st, _ = model.step(t, st, box)
    return st


def same_state(a, b) -> bool:
    return (a.k == b.k and a.layout == b.layout and a.s.tobytes() == b.s.tobytes()
            and a.aw.tobytes() == b.aw.tobytes() and a.u.tobytes() == b.u.tobytes()
            and a.mask == b.mask and list(a.sample_t_ns) == list(b.sample_t_ns)
            and a.u_t_ns == b.u_t_ns and dict(a.stale) == dict(b.stale)
            and a.unexpected == b.unexpected and list(a.stale_ticks) == list(b.stale_ticks))


# ---------------------------------------------------------------- format


def test_round_trip_is_bit_exact_and_the_restored_model_runs_on_identically(scn, model):
    st = fed(model, 40)
    st.unexpected = 3
    st.stale_ticks = [5, 7]
    assert st.stale["obs_1"] > 0 and st.mask == 3 and st.u_t_ns > 0
    data = encode(ident(scn), st, {"seq": {"obs": 20}, "overruns": 4})
    ck = decode(data)
    assert ck.identity == ident(scn) and ck.runtime == {"seq": {"obs": 20}, "overruns": 4}
    assert same_state(ck.state, st) and ck.t == 2.0
    a, b = st.copy(), ck.state
    for k in range(40, 60):
        t = k * DT_NS * 1e-9
        box = [env("obs", 3, t - 0.3, [np.pi, np.e])] if k % 7 == 0 else []
        a, oa = model.step(t, a, box)
        b, ob = model.step(t, b, box)
        assert all(x.x.tobytes() == y.x.tobytes() for x, y in zip(oa, ob))
    assert same_state(a, b)


def test_a_caught_up_checkpoint_equals_the_agent_stepped_with_an_empty_inbox(scn, model):
    st = fed(model, 30)
    ck = decode(encode(ident(scn), st))
    ref = st.copy()
    for k in range(30, 130):
        ref, _ = model.step(k * DT_NS * 1e-9, ref, ())
    got, n = catch_up(model, ck.state, 130, DT_NS)
    assert n == 100 and same_state(got, ref)
    # it moved: the plant under the held input, the predictions of the held samples
    assert not np.array_equal(got.s, st.s)
    assert np.array_equal(got.u_applied, st.u_applied) and got.sample_t_ns == st.sample_t_ns


@pytest.mark.parametrize("cut, why", [
    (lambda d: d[:-7], "truncated ({n} of {N} bytes)"),
    (lambda d: d[:30], "truncated (30 of at least 52 bytes)"),
    (lambda d: b"\x00" * len(d), "not a checkpoint (bad magic)"),
    (lambda d: d[:60] + bytes([d[60] ^ 1]) + d[61:], "checksum mismatch"),
    (lambda d: d + b"x", "1 bytes after the payload"),
    (lambda d: d[:8] + (2).to_bytes(4, "big") + d[12:], "format version 2, expected 1"),
])
def test_decode_refuses_with_the_reason(scn, model, cut, why):
    d = encode(ident(scn), fed(model, 5))
    bad = cut(d)
    with pytest.raises(CheckpointError) as e:
        decode(bad)
    assert str(e.value) == why.format(n=len(bad), N=len(d)) or str(e.value).startswith(why)


def test_a_valid_frame_around_a_bad_payload_is_refused(scn, model):
    import hashlib
    import msgpack

    for payload in (msgpack.packb([1, 2]), b"\xc1\xc1", msgpack.packb({"run": "r1"})):
        data = ckp._HEAD.pack(ckp.MAGIC, 1, len(payload), hashlib.sha256(payload).digest()) + payload
        with pytest.raises(CheckpointError, match="bad payload"):
            decode(data)


def test_mutated_payloads_are_refused_never_crash(scn, model):
    """Bytes of the payload flipped, dropped or inserted, re-framed with a valid length
    and checksum: decode either refuses with CheckpointError or returns a checkpoint."""
    import hashlib

    payload = encode(ident(scn), fed(model, 12), {"seq": {"obs": 3}})[ckp._HEAD.size:]
    rng = np.random.default_rng(7)
    refused = 0
    for _ in range(400):
        b = bytearray(payload)
        for _ in range(rng.integers(1, 4)):
            at = int(rng.integers(0, len(b)))
            op = rng.integers(0, 3)
            if op == 0:
                b[at] = int(rng.integers(0, 256))
            elif op == 1:
                del b[at]
            else:
                b.insert(at, int(rng.integers(0, 256)))
        data = ckp._HEAD.pack(ckp.MAGIC, 1, len(b), hashlib.sha256(b).digest()) + bytes(b)
        try:
            decode(data)
        except CheckpointError:
            refused += 1
    assert refused > 200


@pytest.mark.parametrize("field, value, msg", [
    ("run", "r2", "run id 'r2', expected 'r1'"),
    ("epoch_ns", EPOCH + 1, f"epoch {EPOCH + 1}, expected {EPOCH}"),
    ("agent", 3, "agent 3, expected 2"),
    ("scenario", "ab" * 32, "scenario hash abababababab..., expected"),
    ("dt_ns", 5_000_000, "dt_ns 5000000, expected 50000000"),
])
def test_another_identity_is_refused(scn, model, field, value, msg):
    ck = decode(encode(ident(scn, **{field: value}), fed(model, 3)))
    with pytest.raises(CheckpointError) as e:
        check_identity(ck, ident(scn), model.layout)
    assert str(e.value).startswith(msg)
    check_identity(decode(encode(ident(scn), fed(model, 3))), ident(scn), model.layout)


# ---------------------------------------------------------------- files


def two_checkpoints(tmp_path, scn, model):
    """``.prev`` at tick 10, ``.ckpt`` at tick 20."""
    s10, s20 = fed(model, 10), fed(model, 20)
    write_checkpoint(tmp_path, 2, encode(ident(scn), s10))
    write_checkpoint(tmp_path, 2, encode(ident(scn), s20))
    return s10, s20


def test_the_write_keeps_the_previous_one(tmp_path, scn, model):
    s10, s20 = two_checkpoints(tmp_path, scn, model)
    cur, prev, tmp = checkpoint_paths(tmp_path, 2)
    assert decode(cur.read_bytes()).state.k == 20 and decode(prev.read_bytes()).state.k == 10
    assert not tmp.exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "agent2.ckpt", "agent2.ckpt.prev"]
    lines = []
    got = load_checkpoint(tmp_path, ident(scn), model.layout, warn=lines.append)
    assert got.path == cur and same_state(got.checkpoint.state, s20) and lines == []


@pytest.mark.parametrize("spoil, why", [
    (lambda b: b[: len(b) // 2], "truncated"),
    (lambda b: os.urandom(len(b)), "not a checkpoint (bad magic)"),
])
def test_a_spoilt_checkpoint_falls_back_to_prev_with_one_line(tmp_path, scn, model, spoil, why):
    s10, _ = two_checkpoints(tmp_path, scn, model)
    cur, prev, _ = checkpoint_paths(tmp_path, 2)
    n = len(cur.read_bytes())
    cur.write_bytes(spoil(cur.read_bytes()))
    lines = []
    got = load_checkpoint(tmp_path, ident(scn), model.layout, warn=lines.append)
    assert got.path == prev and same_state(got.checkpoint.state, s10)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"agent 2: checkpoint {cur} refused: {why}"), lines
    if why == "truncated":
        assert lines[0].endswith(f"({n // 2} of {n} bytes)")
    assert got.current_refused


def test_another_run_is_refused_and_the_agent_starts_fresh(tmp_path, scn, model):
    two_checkpoints(tmp_path, scn, model)
    lines = []
    got = load_checkpoint(tmp_path, ident(scn, run="other"), model.layout, warn=lines.append)
    assert got.checkpoint is None and len(lines) == 3, lines
    assert "agent2.ckpt refused: run id 'r1', expected 'other'" in lines[0]
    assert "agent2.ckpt.prev refused: run id 'r1'" in lines[1]
    assert lines[2] == f"agent 2: no usable checkpoint in {tmp_path}: starting fresh"
    # a first start (no file at all) says nothing
    lines.clear()
    assert load_checkpoint(tmp_path / "none", ident(scn), warn=lines.append).checkpoint is None
    assert lines == []


def test_a_checkpoint_from_after_now_is_refused(tmp_path, scn, model):
    two_checkpoints(tmp_path, scn, model)             # ticks 10 (.prev) and 20, dt 0.05 s
    lines = []
    got = load_checkpoint(tmp_path, ident(scn), warn=lines.append, now_ns=15 * DT_NS)
    assert got.checkpoint.state.k == 10 and len(lines) == 1
    assert lines[0].endswith("refused: its time t=1.000 is after the run's current t=0.750")


def test_a_write_that_dies_leaves_the_final_name_whole(tmp_path, scn, model, monkeypatch):
    s10, s20 = two_checkpoints(tmp_path, scn, model)
    cur, prev, tmp = checkpoint_paths(tmp_path, 2)

    def boom(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ckp.os, "fsync", boom)
    with pytest.raises(OSError):
        write_checkpoint(tmp_path, 2, encode(ident(scn), fed(model, 30)))
    monkeypatch.undo()
    assert same_state(decode(cur.read_bytes()).state, s20)       # untouched
    assert same_state(decode(prev.read_bytes()).state, s10)
    assert tmp.exists() and tmp.name.startswith(".")             # the half file is elsewhere


WRITER = r"""
import sys
from agentd.checkpoint import write_checkpoint
blob = open(sys.argv[2], "rb").read()
print("go", flush=True)
while True:
    write_checkpoint(sys.argv[1], 2, blob)
"""


@pytest.mark.multiprocess
def test_sigkill_during_writes_never_leaves_a_half_file(tmp_path, scn, model):
    st = fed(model, 20)
    blob = encode(ident(scn), st, {"pad": "x" * 2_000_000})        # a write takes a while
    src = tmp_path / "blob"
    src.write_bytes(blob)
    d = tmp_path / "ck"
    d.mkdir()
    cur, prev, _ = checkpoint_paths(d, 2)
    rng = np.random.default_rng(1)
    for _ in range(6):
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(d), str(src)],
                             stdout=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
        assert p.stdout.readline().strip() == "go"
        time.sleep(0.05 + 0.2 * rng.random())
        p.send_signal(signal.SIGKILL)
        p.wait()
        p.stdout.close()
        for path in (cur, prev):
            if path.exists():
                assert decode(path.read_bytes()).state.k == 20
        assert cur.exists() or prev.exists()
        assert load_checkpoint(d, ident(scn)).checkpoint is not None


# ---------------------------------------------------------------- the writer thread


def test_the_writer_writes_the_newest_off_the_caller(tmp_path, scn, model):
    w = CheckpointWriter(tmp_path / "new", ident(scn), fsync=False)
    states = [fed(model, k) for k in (4, 8, 12)]
    for st in states:
        w.submit(st, {"seq": {"obs": st.k}})
        st.s[:] = np.nan                     # the writer works on its own copy
    assert w.flush()
    w.close()
    ck = decode((tmp_path / "new" / "agent2.ckpt").read_bytes())
    assert ck.state.k == 12 and np.all(np.isfinite(ck.state.s)) and ck.runtime["seq"]["obs"] == 12
    s = w.stats()
    assert s["written"] + s["superseded"] == 3 and s["errors"] == 0 and s["last_t"] == 0.6


def test_after_a_refused_current_file_the_first_write_keeps_prev(tmp_path, scn, model):
    s10, _ = two_checkpoints(tmp_path, scn, model)
    cur, prev, _ = checkpoint_paths(tmp_path, 2)
    cur.write_bytes(b"garbage")
    got = load_checkpoint(tmp_path, ident(scn), model.layout)
    w = CheckpointWriter(tmp_path, ident(scn), rotate_first=not got.current_refused, fsync=False)
    for k in (30, 40):
        w.submit(fed(model, k))
        assert w.flush()
        if k == 30:
            assert same_state(decode(prev.read_bytes()).state, s10)   # not the garbage
    w.close()
    assert decode(prev.read_bytes()).state.k == 30 and decode(cur.read_bytes()).state.k == 40


# ---------------------------------------------------------------- the runtime



def test_the_runtime_checkpoints_restores_catches_up_and_says_so_once(tmp_path, scn):
    model = build_agent(scn, 3, paper_gains_a(), DT)
    wall = FakeWall(EPOCH)
    wiring = agent_wiring(scn, "r1", DT)
    ident3 = Identity("r1", EPOCH, 3, scn.hash, DT_NS)
    w = CheckpointWriter(tmp_path, ident3, fsync=False)
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, wall), wiring,
                      sleep=wall.sleep, checkpoints=w, checkpoint_every=20)
    rt.subscribe()
    rt.run_loop(max_ticks=50)                       # checkpoints at ticks 0, 20, 40
    assert w.flush()
    w.close()
    assert w.stats()["written"] + w.stats()["superseded"] == 3
    seq_at_kill = dict(rt.seq)
    # killed at tick 50; back at tick 90 (4.5 s later, scale 1)
    wall2 = FakeWall(EPOCH + int(90.5 * DT_NS))
    rt2 = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, wall2), wiring,
                       sleep=wall2.sleep)
    got = load_checkpoint(tmp_path, ident3, model.layout)
    assert got.checkpoint.state.k == 40
    rt2.restore(got.checkpoint)
    said = []
    rt2.on_rejoin = lambda a, b: said.append((a, b))
    rt2.subscribe()
    rt2._inbox.append((int(88 * DT_NS), env("obs", 2, 4.0, [1.0, 2.0])))   # while away
    rt2.run_loop(max_ticks=1)
    assert said == [(2.0, 4.5)]
    assert rt2.lost_before_rejoin == 1 and rt2.k == 91 and rt2.catch_up_ticks == 50
    # nothing arrived in the first run: the restored, caught-up agent is the one that ran
    assert same_state(rt2.state, quiet(model, 91))
    # the sequence numbers go on as if it had published while away: past the killed one's
    assert seq_at_kill["obs"] == 25 and rt2.seq["obs"] == 20 + 25 + 1
    s = rt2.stats()
    assert s["restored_from"] == 2.0 and s["rejoined_at"] == 4.5 and s["restores"] == 1


def quiet(model, k: int):
    """The agent after ``k`` ticks with nothing arriving."""
    st, _ = catch_up(model, model.initial_state(), k, DT_NS)
    return st
