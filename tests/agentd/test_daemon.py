"""The daemon's loop (absolute deadlines, overruns, late start) and the process itself
(real Zenoh on loopback: telemetry, liveliness, SIGTERM, refusals)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agentd.daemon import AgentRuntime
from agentd.model import build_agent
from agentd_testlib import PAPER_A, FakeWall, agent_wiring, paper_gains_a
from scenario import load_scenario
from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock
from mascore.errors import ConfigError
from mascore.logfmt import node_lines, parse_line

EPOCH = 5_000_000_000_000
AGENTD = str(Path(sys.executable).with_name("agentd"))



class CostlyModel:
    """Wraps a model; tick k costs ``cost[k]`` wall ns."""

    def __init__(self, model, wall: FakeWall, cost: dict[int, int]) -> None:
        self.m, self.wall, self.cost = model, wall, cost
        self.id, self.in_links, self.dims = model.id, model.in_links, model.dims
        self.publish_every = model.publish_every
        self.publish_phase = model.publish_phase
        self.starts: list[int] = []

    def initial_state(self):
        return self.m.initial_state()

    def step(self, t, state, inbox):
        self.starts.append(self.wall.ns)
        self.wall.ns += self.cost.get(state.k, 0)
        return self.m.step(t, state, inbox)


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


def test_absolute_deadlines_overruns_and_catch_up(scn):
    scale, tick_hz = 4.0, 200.0
    dt = scale / tick_hz
    period_ns = int(1e9 / tick_hz)
    wall = FakeWall(EPOCH - 3 * period_ns)                    # start before the epoch
    model = CostlyModel(build_agent(scn, 0, None, dt), wall, {5: int(3.5 * period_ns),
                                                                 12: period_ns // 3})
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, scale, wall),
                      agent_wiring(scn, "dl", dt, scale),
                      sleep=wall.sleep, wake_every=1)
    beats: list[int] = []                      # the wall clock at each heartbeat
    rt.beat = lambda: beats.append(wall.ns)
    rt.run_loop(duration=20 * dt)
    assert rt.k == 20 and rt.catch_up_ticks == 0
    # one beat per tick, from the loop itself: just before the tick's step
    assert beats == model.starts
    starts = np.array(model.starts) - EPOCH
    deadlines = np.arange(20) * period_ns
    late = starts - deadlines
    # on time except after the long tick 5: ticks 6..8 run back to back at 8.5 periods
    assert np.all(late[[0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13, 19]] == 0)
    assert np.all(starts[6:9] == int(8.5 * period_ns))
    assert rt.overruns == 3                    # ticks 5, 6, 7 ended after the next deadline
    assert rt.overrun_ticks == [5, 6, 7] and rt.stats()["overrun_ticks"] == [5, 6, 7]
    # no drift: a tick that costs a third of a period does not shift the next deadline
    assert late[13] == 0
    assert list(rt.lateness_ns) == list(late)


def _runtime_with_arrivals(scn, wake_every: int, agent: int = 2, src: int = 1, p: int = 1):
    """Follower ``agent`` (2) of paper (a) on a fake wall clock, with obs samples of
    follower ``src`` (1) and commands already in its inbox at given arrival instants
    (scenario ns): some in the interval of an odd tick, some in an even one's, one
    exactly at a tick's time."""
    dt = 0.005
    wall = FakeWall(EPOCH)
    model = CostlyModel(build_agent(scn, agent, paper_gains_a(), dt), wall, {})
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, wall),
                      agent_wiring(scn, "wk", dt), sleep=wall.sleep, wake_every=wake_every)
    tick = 5_000_000
    arrivals = [3 * tick - 1, 3 * tick + 1, 4 * tick, 6 * tick + 7, 9 * tick - 2, 12 * tick + 3]
    for q, a in enumerate(arrivals):
        obs = wire.decode(wire.pack("wk", "obs", src, q, max(0, a - 2 * tick), [0.1 * q] * 4))
        act = wire.decode(wire.pack("wk", "act", agent, q, max(0, a - tick), [0.01 * q] * p))
        rt._inbox += [(a, obs), (a, act)]
    return rt, model, wall


def test_the_loop_wakes_when_it_publishes_and_computes_what_ticking_every_tick_does(scn):
    """Default: one wake-up per publication (every second tick at 200/100 Hz).  The
    ticks in between run at the next wake, each with what had arrived by its own time:
    the states are bit for bit those of a loop that wakes on every tick."""
    ref, ref_model, _ = _runtime_with_arrivals(scn, 1)
    ref.run_loop(duration=0.1)
    rt, model, wall = _runtime_with_arrivals(scn, None)
    assert rt.wake_every == 2 == model.publish_every
    seen: list = []
    step = model.m.step

    def spy(t, state, inbox):
        seen.append((round(t * 1e9), sorted(e.seq for e in inbox)))
        return step(t, state, inbox)

    model.m.step = spy
    rt.run_loop(duration=0.1)
    # ticks 0, 2, ..., 18 wake; so does the run's last tick, 19, at its own time
    assert rt.k == ref.k == 20 and rt.wakes == 11 and ref.wakes == 20
    assert np.array_equal(rt.state.s, ref.state.s)           # bit for bit
    assert rt.state.sample_t_ns == ref.state.sample_t_ns
    starts = np.array(model.starts) - EPOCH
    # tick 2m - 1 runs at tick 2m's deadline, just before it
    assert list(starts) == [0] + [((k + 1) // 2) * 2 * 5_000_000 for k in range(1, 19)] + [
        95_000_000]
    # each tick took what had arrived by its own nominal time (t_3 = 15 ms takes the
    # message at 15 ms - 1 ns; the one at 15 ms + 1 ns waits for tick 4)
    got = {t: s for t, s in seen if s}
    assert got == {15_000_000: [0, 0], 20_000_000: [1, 1, 2, 2], 35_000_000: [3, 3],
                   45_000_000: [4, 4], 65_000_000: [5, 5]}
    # lateness is the wake tick's: one figure per wake, and held_back counts what a wake
    # tick left for later (here: what the test put in the inbox ahead of time), not
    # what a tick run at a later wake holds by design
    assert len(rt.lateness_ns) == 11 and set(rt.lateness_ns) == {0} and rt.overruns == 0
    arrivals = [a for a, _ in _runtime_with_arrivals(scn, 1)[0]._inbox]
    wake_ticks = [*range(0, 20, 2), 19]
    assert rt.held_back == sum(a > k * 5_000_000 for k in wake_ticks for a in arrivals)
    with pytest.raises(ConfigError, match="wake_every"):
        AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, wall),
                     agent_wiring(scn, "wk", 0.005), wake_every=0)


def test_staggered_publication_wakes_on_the_agents_own_phase(scn):
    """``runtime.publication = "staggered"``: follower 3 publishes (and its loop wakes)
    on the odd ticks; its states are still bit for bit those of a loop waking every tick."""
    import dataclasses

    stg = scn.replace(runtime=dataclasses.replace(scn.runtime, publication="staggered"))
    ref, _, _ = _runtime_with_arrivals(stg, 1, agent=3, src=2, p=2)
    ref.run_loop(duration=0.1)
    rt, model, _ = _runtime_with_arrivals(stg, None, agent=3, src=2, p=2)
    assert model.publish_phase == 1 == rt.wake_phase and rt.wake_every == 2
    bus = rt.bus
    got: list = []
    bus.subscribe(rt.wiring.out_keys(3)[0], lambda key, payload: got.append(payload))
    rt.run_loop(duration=0.1)
    assert rt.k == ref.k == 20 and np.array_equal(rt.state.s, ref.state.s)
    assert rt.state.sample_t_ns == ref.state.sample_t_ns
    # wakes at ticks 1, 3, ..., 19 (the last tick is a wake tick itself), after tick 0's
    # wake-up at the start: the first wake runs ticks 0 and 1
    starts = np.array(model.starts) - EPOCH
    assert list(starts[:2]) == [5_000_000, 5_000_000] and rt.wakes == 10
    ticks = sorted(wire.decode(item).t_ns // 5_000_000 for b in got
                   for kind, _, item in wire.unpack_bundle(b) if kind == "obs")
    assert ticks == list(range(1, 20, 2))


def test_late_start_fast_forwards_open_loop(scn, tmp_path):
    from mascore.status import NodeStatus, read_beat

    dt = 0.05
    wall = FakeWall(EPOCH + 1_230_000_000)                   # 1.23 s (scale 1) after the epoch
    model = build_agent(scn, 3, paper_gains_a(), dt)
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, wall), agent_wiring(scn, "ff", dt),
                      sleep=wall.sleep)
    status = NodeStatus(tmp_path / "agent3.json", "agent3")
    rt.beat = status.beat
    try:
        rt.run_loop(max_ticks=1)
        assert read_beat(tmp_path / "agent3.json")[:2] == (os.getpid(), 25)
    finally:
        status.close()
    assert rt.catch_up_ticks == 24 and rt.k == 25            # a beat per step caught up, + 1
    ref = model.initial_state()
    for k in range(25):
        ref, _ = model.step(k * dt, ref, [])
    assert np.allclose(rt.state.s, ref.s)
    assert rt.seq["obs"] == 1                  # tick 24 only: nothing for the fast-forwarded ones


def test_publishes_on_the_wire_keys(scn):
    dt = 0.01
    wall = FakeWall(EPOCH)
    bus = MemoryBus()
    got: list[tuple[str, wire.Envelope]] = []
    messages: list[str] = []

    def on(k: str, p: bytes) -> None:        # a period bundle's items, each as its own
        messages.append(k)
        if k.split("/")[-2] == wire.OUT:
            got.extend((f"{k}:{kind}", wire.decode(q, senders={2: 1}))
                       for kind, src, q in wire.unpack_bundle(p) if src == 2)
        else:
            got.append((k, wire.decode(p)))

    bus.subscribe("mas/pk/**", on)
    model = build_agent(scn, 2, paper_gains_a(), dt)
    rt = AgentRuntime(model, bus, ScenarioClock(EPOCH, 1.0, wall), agent_wiring(scn, "pk", dt),
                      sleep=wall.sleep, tel_batch=1)
    rt.run_loop(duration=0.04)                                # ticks 0..3, publish on 0 and 2
    # one message per publication tick for netem (obs and act), one of telemetry
    assert messages == ["mas/pk/raw/out/2", "mas/pk/tel/2"] * 2
    keys = [k for k, _ in got]
    assert keys == ["mas/pk/raw/out/2:obs", "mas/pk/raw/out/2:act", "mas/pk/tel/2"] * 2
    assert [e.kind for _, e in got] == ["obs", "act", "tel"] * 2
    e = got[3][1]
    assert e.kind == "obs" and e.src == 2 and e.seq == 1 and e.t_ns == 20_000_000
    tel = got[5][1]
    assert set(tel.aux) == {"x", "y", "xi", "u", "u_applied", "stale_1", "stale_3"}
    assert tel.aux["stale_1"] == (0.0,)                      # t = 0.02 s: not stale yet


def test_telemetry_travels_in_batches_and_nothing_is_lost(scn):
    dt = 0.01
    wall = FakeWall(EPOCH)
    bus = MemoryBus()
    got = []
    bus.subscribe("mas/tb/tel/*", lambda k, p: got.append(p))
    model = build_agent(scn, 2, paper_gains_a(), dt)
    rt = AgentRuntime(model, bus, ScenarioClock(EPOCH, 1.0, wall), agent_wiring(scn, "tb", dt),
                      sleep=wall.sleep, tel_batch=4)
    rt.run_loop(duration=0.2)                                 # 20 ticks: 10 publications
    assert len(got) == 2                                      # 4 + 4, 2 waiting
    rt.close()                                                # ... flushed at close
    assert len(got) == 3
    rows = [wire.decode(p) for b in got for _, _, p in wire.unpack_bundle(b)]
    assert [r.seq for r in rows] == list(range(10))
    assert [r.t_ns for r in rows] == [k * 20_000_000 for k in range(10)]


def test_a_late_tick_sees_only_what_arrived_by_its_nominal_time(scn):
    dt = 0.05
    wall = FakeWall(EPOCH + 2_000_000_000)                    # t = 2.0 s, scale 1
    bus = MemoryBus()
    model = build_agent(scn, 1, paper_gains_a(), dt)
    rt = AgentRuntime(model, bus, ScenarioClock(EPOCH, 1.0, wall), agent_wiring(scn, "hb", dt),
                      sleep=wall.sleep)
    rt.subscribe()
    key = wire.link_key("hb", "obs", 0, 1)
    bus.publish(key, wire.pack("hb", "obs", 0, 0, 1_000_000_000, [1.0, 0.0]))   # arrives at 2.0
    wall.ns += 30_000_000                                                        # 2.03 s
    bus.publish(key, wire.pack("hb", "obs", 0, 1, 1_020_000_000, [2.0, 0.0]))   # arrives at 2.03
    for k in range(40):                                       # tick 40 (t = 2.0) runs at 2.03
        rt.state, _ = model.step(k * dt, rt.state, [])
    rt.tick(40)
    assert rt.state.sample_t_ns[0] == 1_000_000_000 and rt.held_back == 1
    rt.tick(41)                                               # t = 2.05: now it is due
    assert rt.state.sample_t_ns[0] == 1_020_000_000


def test_the_daemon_ticks_on_the_simulations_integer_grid(tmp_path):
    """tick_hz 300: dt is 3_333_333 ns in the daemon as in the simulation (not 1/300 s)."""
    from agentd.daemon import RunConfig, load_agent
    from agentd.model import default_publish_every
    from agentd.simulate import SimConfig
    from agentd_testlib import paper_gains_record
    from design.gains import save_gains

    scn = load_scenario(PAPER_A)
    gains = tmp_path / "g.json"
    save_gains(paper_gains_record(scn), gains)
    cfg = RunConfig(str(PAPER_A), 2, str(gains), "grid", 1, tick_hz=300.0, publish_hz=100.0)
    _, model, wiring = load_agent(cfg)
    sim = SimConfig(tick_hz=300.0, publish_hz=100.0)
    assert wiring.grid.dt_ns == sim.dt_ns == 3_333_333
    assert model.dt == sim.dt == wiring.grid.dt and model.publish_every == sim.publish_every
    rt = AgentRuntime(model, MemoryBus(), ScenarioClock(EPOCH, 1.0, FakeWall(EPOCH)), wiring)
    assert rt.t_ns(3000) == 3000 * 3_333_333 == sim.dt_ns * 3000
    assert [k for k, _, _ in rt.link_keys()] == [r.link_key for r in wiring.in_links(2)]
    from netem.wiring import publish_every

    assert default_publish_every(scn) == publish_every(scn.runtime.tick_hz,
                                                       scn.runtime.publish_hz)


def test_a_whole_cluster_in_one_process_matches_the_simulation():
    """Leader, followers, the delay proxy and the monitor on one MemoryBus, on the
    wiring every driver shares: the agents' telemetry is the simulation's, bit for bit."""
    import numpy as np

    from agentd.model import build_agent
    from agentd.monitor import Monitor
    from agentd.runtime import AgentRuntime
    from agentd.simulate import SimConfig, simulate
    from agentd_testlib import paper_gains_a
    from mascore import wire
    from mascore.bus import MemoryBus
    from mascore.clock import ScenarioClock
    from netem.proxy import DelayProxy, ProxyConfig
    from netem.wiring import build_wiring, time_grid

    scn = load_scenario(PAPER_A)
    gains = paper_gains_a()
    run, duration = "one", 2.0
    grid = time_grid(200.0, 100.0, 1.0)
    wiring = build_wiring(run, scn.links, grid)
    wall = [10 ** 18]
    clock = ScenarioClock(wall[0], 1.0, lambda: wall[0])
    bus = MemoryBus()
    proxy = DelayProxy(scn.links, ProxyConfig(run, rate_hz=grid.publish_hz, horizon=duration,
                                              grid_ns=grid.release_ns,
                                              grid_offset_ns=grid.release_offset_ns),
                       clock=clock, bus=bus)
    proxy._declare_publishers()                  # driven by hand: no release thread
    for expr in wiring.raw_subscriptions(every_sender=True):
        bus.subscribe(expr, proxy.handle_raw)
    mon = Monitor(scn, run, clock)
    mon.attach(bus)
    tel: dict[int, list] = {}
    bus.subscribe(wire.tel_expr(run), lambda k, p: tel.setdefault(
        int(k.rsplit("/", 1)[1]), []).extend(wire.decode(row).aux["x"]
                                             for _, _, row in wire.unpack_bundle(p)))
    rts = []
    for i in (0, *scn.ids):
        model = build_agent(scn, i, gains if i else None, grid.dt, grid.publish_every)
        rt = AgentRuntime(model, bus, clock, wiring)
        rt.declare_publishers()
        rt.subscribe()
        rts.append(rt)
    for k in range(grid.ticks(duration)):
        wall[0] = clock.wall_of(grid.t_ns(k))
        proxy._publish(proxy.sched.due(clock.now_ns()))
        for rt in rts:
            rt.tick(k)
            rt.k = k + 1
    for rt in rts:
        rt.flush_telemetry()                   # the rows of the last, partial batch
    sim = simulate(scn, gains, SimConfig(duration=duration, tick_hz=200.0, publish_hz=100.0))
    for i in (0, *scn.ids):
        want = sim.agents[i].series["x"]
        assert np.array_equal(np.array(tel[i]), want), i
    for rt in rts:
        s = rt.stats()
        assert s["wire"]["total_rejected"] == 0 and s["handler_errors"] == 0
        assert rt.id == 0 or s["wire"]["accepted"] > 0
    c = mon.counters()
    assert c["telemetry"]["handler_errors"] == 0 and mon.process() > 0
    assert proxy.snapshot()["rejected"] == {}


# ---------------------------------------------------------------- real processes


def _port(offset: int) -> int:
    return 20000 + (os.getpid() * 7 + offset) % 20000


@pytest.fixture()
def router():
    from mascore.bus import open_router

    ep = f"tcp/127.0.0.1:{_port(11)}"
    r = open_router([ep])
    yield ep
    r.close()


def _agentd(*args, **kw):
    # PYTHONFAULTHANDLER: a child that hangs is sent SIGABRT by _finish and prints where.
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONFAULTHANDLER="1")
    return subprocess.Popen([AGENTD, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, **kw)


def _finish(proc, timeout: float) -> tuple[str, str]:
    """``communicate`` with a deadline; on a hang, fail with the child's thread stacks."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)          # faulthandler dumps every thread's stack
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"agentd did not exit within {timeout} s; stdout:\n{out[-2000:]}\n"
                    f"stderr (thread stacks):\n{err[-6000:]}")


@pytest.mark.multiprocess
@pytest.mark.slow
def test_leader_process_telemetry_liveliness_and_sigterm(router, tmp_path):
    from mascore.bus import ZenohBus

    run = f"d{os.getpid()}"
    stats = tmp_path / "stats.json"
    got: list[wire.Envelope] = []
    lock = threading.Lock()
    with ZenohBus(connect=(router,)) as bus:
        def on(k, p):
            # telemetry travels in batches of rows, obs in the period bundle
            bundled = k.split("/")[2] == "tel" or k == wire.out_key(run, 0)
            rows = [row for _, _, row in wire.unpack_bundle(p)] if bundled else [p]
            with lock:
                got.extend(wire.decode(r, run=run) for r in rows)

        bus.subscribe(wire.run_expr(run), on)
        epoch = time.time_ns() + 300_000_000
        proc = _agentd("run", str(PAPER_A), "--agent", "0", "--run-id", run, "--epoch-ns",
                       str(epoch), "--time-scale", "5", "--connect", router, "--stats", str(stats))
        try:
            deadline = time.time() + 20
            while time.time() < deadline:
                with lock:
                    if sum(e.kind == "tel" for e in got) >= 50:
                        break
                time.sleep(0.05)
            alive: list[tuple[str, bool]] = []
            live = bus.subscribe_liveliness(wire.alive_expr(run),
                                            lambda k, up: alive.append((k, up)))
            deadline = time.time() + 5
            while not alive and time.time() < deadline:
                time.sleep(0.05)
            live.close()
            assert alive == [(wire.alive_key(run, 0), True)], alive
            proc.send_signal(signal.SIGTERM)
            out, err = _finish(proc, 30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    said = node_lines(out)
    assert any(ln.startswith("agent 0: up (") for ln in said), out
    last = parse_line(out.splitlines()[-1])        # the final counters
    assert last[1:3] == ("INFO", "agent 0") and " ticks to t=" in last.text, out
    s = json.loads(stats.read_text())
    assert s["ticks"] > 50 and s["published"]["tel"] >= 50, s
    assert 0.0 <= s["host_steal_fraction"] <= 1.0, s          # Linux: /proc/stat is there
    assert f"host steal {100 * s['host_steal_fraction']:.1f} %" in last.text
    with lock:
        tel = [e for e in got if e.kind == "tel"]
        obs = [e for e in got if e.kind == "obs"]
    assert len(obs) >= 50, (len(obs), len(tel))
    # the published state is the leader's exact trajectory at the send time
    A0, x0 = load_scenario(PAPER_A).leader.A, load_scenario(PAPER_A).leader.x0
    from scipy.linalg import expm

    for e in obs[:20]:
        assert np.allclose(e.x, expm(A0 * e.t) @ x0, atol=1e-9)
    # send times on the tick grid (dt = 5 / 200 s), sequence numbers consecutive
    assert all(e.t_ns % 25_000_000 == 0 for e in tel)
    seqs = [e.seq for e in tel]
    assert seqs == sorted(set(seqs))                       # in order, no duplicates
    # Zenoh publishers drop rather than block (CongestionControl.DROP): allow a few
    assert len(seqs) >= 0.95 * (seqs[-1] - seqs[0] + 1), seqs


@pytest.mark.multiprocess
@pytest.mark.slow
def test_epoch_file_is_a_start_barrier(router, tmp_path):
    from mascore.status import read_beat, read_status

    epoch_file = tmp_path / "epoch"
    stats = tmp_path / "stats.json"
    status = tmp_path / "agent0.json"
    proc = _agentd("run", str(PAPER_A), "--agent", "0", "--run-id", f"e{os.getpid()}",
                   "--epoch-file", str(epoch_file), "--time-scale", "10", "--connect", router,
                   "--duration", "2", "--stats", str(stats), "--status", str(status))
    try:
        line = proc.stdout.readline()
        assert "ready, waiting for the epoch" in line, line + proc.stderr.read()
        doc = read_status(status)                 # written before the line is printed
        assert doc["phase"] == "ready" and doc["pid"] == proc.pid and doc["role"] == "agent0"
        c0 = read_beat(status)[1]
        time.sleep(0.3)
        assert proc.poll() is None and not stats.exists()
        assert read_beat(status)[1] > c0          # the wait for the epoch beats too
        epoch = time.time_ns() + 200_000_000
        (tmp_path / "e.tmp").write_text(f"{epoch}\n")
        os.replace(tmp_path / "e.tmp", epoch_file)
        out, err = _finish(proc, 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert any(ln.startswith("agent 0: up (") for ln in node_lines(out)), out
    assert "after the epoch" not in err
    s = json.loads(stats.read_text())
    assert s["ticks"] == 40 and s["catch_up_ticks"] == 0
    doc = read_status(status)
    assert doc["phase"] == "done" and "late" not in doc and "back" not in doc
    pid, count, _ = read_beat(status)
    assert pid == proc.pid and count >= 40 + 4, count     # a beat per tick, one per phase


@pytest.mark.multiprocess
def test_sigterm_while_waiting_for_the_epoch(router, tmp_path):
    proc = _agentd("run", str(PAPER_A), "--agent", "0", "--run-id", "w", "--epoch-file",
                   str(tmp_path / "never"), "--connect", router)
    try:
        assert "waiting for the epoch" in proc.stdout.readline()
        proc.send_signal(signal.SIGTERM)
        out, err = _finish(proc, 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and "stopped before the epoch" in out, err


def _gains_file(tmp_path, name, mutate):
    from dataclasses import replace

    from agentd_testlib import paper_gains_record
    from design.gains import save_gains

    scn = load_scenario(PAPER_A)
    g = mutate(paper_gains_record(scn), replace)
    path = tmp_path / name
    save_gains(g, path)
    return str(path)


@pytest.mark.multiprocess
@pytest.mark.parametrize("name, mutate, msg", [
    ("other.json", lambda g, r: r(g, scenario_hash="0" * 64), "hash"),
    ("dims.json", lambda g, r: r(g, agents=tuple(r(a, K1=a.K1[:, :2]) if a.id == 2 else a
                                                  for a in g.agents)), "K1"),
])
def test_gains_refusals_exit_2(tmp_path, name, mutate, msg):
    path = _gains_file(tmp_path, name, mutate)
    p = _agentd("run", str(PAPER_A), "--agent", "2", "--gains", path, "--run-id", "x",
                "--epoch-ns", str(time.time_ns()), "--connect", "tcp/127.0.0.1:1")
    out, err = p.communicate(timeout=30)
    lines = err.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and msg in lines[0], err


@pytest.mark.multiprocess
@pytest.mark.parametrize("args, msg", [
    (["--agent", "7"], "--agent: 7 is not in scenario 'paper-a'"),
    (["--agent", "2"], "--gains: follower 2 needs a gains file"),
    (["--agent", "2", "--gains", "/nonexistent.json"], "--gains: /nonexistent.json: no such file"),
    (["--agent", "0", "--time-scale", "0.5"], "--time-scale: must be a number >= 1"),
    (["--agent", "0", "--run-id", "a/b"], "--run-id: must be a non-empty key chunk"),
    (["--agent", "0", "--epoch-file", "/tmp/x"], "--epoch-ns, --epoch-file: give exactly one"),
    (["--agent", "0", "--rt-priority", "120"], "--rt-priority: must be 0 (off) .. 99"),
    (["--agent", "0"], "--connect: cannot open a Zenoh client session with tcp/127.0.0.1:1"),
])
def test_refusals_exit_2_with_one_line(args, msg):
    base = {"--run-id": "x", "--epoch-ns": str(time.time_ns())}
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    argv = ["run", str(PAPER_A)] + [v for kv in base.items() for v in kv] + [
        "--connect", "tcp/127.0.0.1:1"]
    p = _agentd(*argv)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0], err
