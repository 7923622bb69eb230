"""The proxy's logic on the in-process bus (real wall clock, no network)."""

from __future__ import annotations

import json
import threading
import time

import msgpack
import pytest

from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock
from scenario.links import parse_links
from netem.proxy import DelayProxy, ProxyConfig
from netem.scheduler import Scheduler

RUN = "t1"


def mk_links():
    return parse_links([
        {"kind": "obs", "src": 1, "dst": 2,
         "profile": {"kind": "sin", "offset": 0.08, "amp": 0.04, "omega": 5.0}},
        {"kind": "obs", "src": 1, "dst": 3, "profile": {"kind": "constant", "value": 0.03}},
        {"kind": "act", "src": 2, "dst": 2, "profile": {"kind": "constant", "value": 0.02}},
    ], base_dir=None, seed=5)


class Receiver:
    def __init__(self, bus, clock):
        self.got = []
        self.lock = threading.Lock()
        self.clock = clock
        bus.subscribe(wire.link_expr(RUN), self.cb)

    def cb(self, key, payload):
        t = time.time_ns()
        with self.lock:    # netem's bundles split into what each link delivered
            for kind, src, dst, p in wire.deliveries(key, payload):
                self.got.append((wire.link_key(RUN, kind, src, dst), t, p))


class PlainSleeper(threading.Thread):
    """The floor: how late a plain thread of this process wakes for a wall-clock
    target, measured while the proxy runs (the same host, the same moments)."""

    def __init__(self, n: int = 60, period_s: float = 0.005, lead_s: float = 0.04) -> None:
        super().__init__(daemon=True)
        self.n, self.period_ns, self.lead_ns = n, int(period_s * 1e9), int(lead_s * 1e9)
        self.late: list[int] = []

    def run(self) -> None:
        start = time.time_ns() + self.lead_ns
        for k in range(self.n):
            target = start + k * self.period_ns
            dt = target - time.time_ns()
            if dt > 0:
                time.sleep(dt * 1e-9)
            self.late.append(time.time_ns() - target)

    def median_ns(self) -> int:
        return sorted(self.late)[len(self.late) // 2]


def test_period_bundles_are_taken_apart_and_bad_items_counted_alone():
    """An agent's period bundle (``raw/out/<src>``): each item goes out as if it had come
    on its own key, bytes unchanged; a bundle that is not one is counted once on every
    link of its sender, an item of another sender or kind on its own, and the good
    items of the same bundle still go out."""
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    rx = Receiver(bus, clock)
    with DelayProxy(mk_links(), ProxyConfig(RUN), clock=clock, bus=bus) as proxy:
        sent = []
        for k in range(10):
            t = clock.now_ns()
            obs1 = wire.pack(RUN, "obs", 1, k, t, [1.0, 2.0])
            act2 = wire.pack(RUN, "act", 2, k, t, [0.5])
            bus.publish(wire.out_key(RUN, 1), wire.pack_bundle([("obs", 1, obs1)]))
            # agent 2's bundle carries its act, a forged obs of agent 1 and a tel row
            bus.publish(wire.out_key(RUN, 2), wire.pack_bundle(
                [("act", 2, act2), ("obs", 1, obs1), ("tel", 2, act2)]))
            bus.publish(wire.out_key(RUN, 1), b"\xc1not a bundle")
            # an item whose envelope is bad (another run): counted, as on its own key
            bus.publish(wire.out_key(RUN, 1), wire.pack_bundle(
                [("obs", 1, wire.pack("other", "obs", 1, k, t, [1.0]))]))
            bus.publish(wire.out_key(RUN, 9), wire.pack_bundle([("obs", 9, obs1)]))  # no link
            sent.append((obs1, act2))
            time.sleep(0.005)
        time.sleep(0.3)
        st = proxy.snapshot()
    got: dict[str, list[bytes]] = {}
    for key, _, p in rx.got:
        got.setdefault(key, []).append(p)
    assert got[wire.link_key(RUN, "obs", 1, 2)] == [o for o, _ in sent]
    assert got[wire.link_key(RUN, "obs", 1, 3)] == [o for o, _ in sent]
    assert got[wire.link_key(RUN, "act", 2, 2)] == [a for _, a in sent]
    rej = st["rejected"]
    assert rej["bad_sender"] == 10 and rej["bad_kind"] == 10
    assert rej["bad_bundle"] == 10 and rej["wrong_run"] == 10
    links = st["links"]
    assert links["obs/1/2"]["malformed_by_reason"] == {"bad_bundle": 10, "wrong_run": 10}
    assert links["act/2/2"]["malformed_by_reason"] == {"bad_sender": 10, "bad_kind": 10}
    assert links["obs/1/2"]["out"] == 10 and links["act/2/2"]["out"] == 10


def test_delays_fanout_and_malformed_input():
    """Checked by breaking the release loop to sleep 8 ms before each release: it fails
    (the median lateness against the plain sleeper's)."""
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = mk_links()
    rx = Receiver(bus, clock)
    stats = []
    floor = PlainSleeper()
    bus.subscribe(wire.stats_key(RUN, 0), lambda k, p: stats.append(msgpack.unpackb(p)))
    with DelayProxy(links, ProxyConfig(RUN, stats_period=0.2), clock=clock, bus=bus) as proxy:
        floor.start()
        sent = []
        for k in range(30):
            t = clock.now_ns()
            p = wire.pack(RUN, "obs", 1, k, t, [1.0, 2.0])
            bus.publish(wire.raw_key(RUN, "obs", 1), p)
            sent.append((k, t, p))
            # Garbage interleaved with good messages.
            bus.publish(wire.raw_key(RUN, "obs", 1), b"\xc1not msgpack")
            bus.publish(wire.raw_key(RUN, "obs", 1), wire.pack("other", "obs", 1, k, t, [1.0]))
            bus.publish(wire.raw_key(RUN, "obs", 1), wire.pack(RUN, "obs", 7, k, t, [1.0]))
            bus.publish(wire.raw_key(RUN, "obs", 1),
                        wire.pack(RUN, "obs", 1, k, t + 10**12, [1.0]))
            bus.publish(wire.raw_key(RUN, "obs", "x"), p)
            time.sleep(0.005)
        bus.publish(wire.raw_key(RUN, "act", 2), wire.pack(RUN, "act", 2, 0, clock.now_ns(), [0.1]))
        bus.publish(wire.raw_key(RUN, "obs", 1), b"\x00" * (wire.MAX_PAYLOAD + 1))
        time.sleep(0.4)
        summary = proxy.summary_table()
    floor.join(10.0)
    assert len(floor.late) == floor.n
    by_key = {}
    for key, t, p in rx.got:
        by_key.setdefault(key, []).append((t, p))
    assert len(by_key[wire.link_key(RUN, "obs", 1, 2)]) == 30
    assert len(by_key[wire.link_key(RUN, "obs", 1, 3)]) == 30
    assert len(by_key[wire.link_key(RUN, "act", 2, 2)]) == 1
    l12 = links[0]
    late = []
    for t_recv, p in by_key[wire.link_key(RUN, "obs", 1, 2)]:
        env = wire.decode(p)
        target = clock.wall_of(env.t_ns + int(l12.profile.tau(env.t_ns * 1e-9) * 1e9))
        assert p == sent[env.seq][2]                    # bytes unchanged
        assert t_recv >= target                          # never early
        late.append(t_recv - target)
    # On time to the host's scheduling: the median lateness within 10 times a plain
    # thread's wake-up lateness measured meanwhile (taken as at least 0.5 ms, so that a
    # quiet host's microseconds do not make the bound finer than the proxy's own work).
    # The 1 s on the worst is a guard against a stuck release only.
    p50, ref = sorted(late)[len(late) // 2], max(floor.median_ns(), 500_000)
    assert p50 < 10 * ref, (p50, floor.median_ns())
    assert max(late) < 1_000_000_000
    st = proxy.snapshot()
    rej = st["rejected"]
    assert rej["not_msgpack"] == 30 and rej["wrong_run"] == 30 and rej["bad_sender"] == 30
    assert rej["future_time"] == 30 and rej["oversize"] == 1
    assert st["bad_keys"] == 30
    assert st["links"]["obs/1/2"]["malformed"] == 121
    assert st["links"]["obs/1/2"]["malformed_by_reason"]["not_msgpack"] == 30
    assert st["links"]["act/2/2"]["malformed"] == 0
    assert stats and stats[-1]["links"]["obs/1/2"]["out"] == 30
    # Periodic stats are not final; the one published at stop is, and only that one.
    assert stats[-1]["final"] is True and not any(d["final"] for d in stats[:-1])
    assert len(stats) >= 2
    assert "obs/1/2" in summary and "rejected:" in summary
    # the release error by stage: one entry per release instant (bundles: one or more
    # releases each), each stage non-negative, and their sum bounded by the links' error
    stages = stats[-1]["release_stages"]
    assert set(stages) == {"wake", "puts", "after"}
    n = stages["wake"]["count"]
    assert 0 < n <= 61 and all(stages[k]["count"] == n for k in stages), stages
    assert all(stages[k]["min_ns"] >= 0 for k in stages), stages
    assert stages["wake"]["p50_ns"] + stages["puts"]["p50_ns"] <= \
        max(l["error"]["max_ns"] for l in stats[-1]["links"].values() if l["error"]["count"])


def test_admin_get_and_set_profile():
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = mk_links()
    proxy = DelayProxy(links[:2], ProxyConfig(RUN, shard=(0, 2)), clock=clock, bus=bus,
                       all_links=links)
    r = proxy.handle_admin(None)
    assert r["ok"] and r["shard"] == "0/2" and [l["dst"] for l in r["links"]] == [2, 3]
    assert r["links"][0] == links[0].to_table()
    new = {"kind": "cos", "offset": 1.0, "amp": 0.5, "omega": 2.0}
    r = proxy.handle_admin(json.dumps({"op": "set_profile", "link": "obs/1/3",
                                       "profile": new}).encode())
    assert r["ok"] and r["link"]["profile"] == new
    assert proxy.sched.link("obs/1/3").profile.to_table() == new
    before = proxy.sched.link("obs/1/2")
    for req, msg in [
        ({"op": "set_profile", "link": "obs/1/2",
          "profile": {"kind": "sin", "offset": 1, "amp": 1, "omega": "x"}},
         "profile.omega: must be a finite number, got 'x'"),
        ({"op": "set_profile", "link": "obs/1/2"}, "profile: required"),
        ({"op": "set_profile", "link": "obs/9/9", "profile": new}, "no link 'obs/9/9'"),
        ({"op": "explode"}, "op: must be get, set_profile, set_link or fault, got 'explode'"),
        ({"op": "set_profile", "link": "obs/1/2", "profile": new, "x": 1}, "x: unknown key"),
    ]:
        r = proxy.handle_admin(json.dumps(req).encode())
        assert r == {"ok": False, "error": r["error"]} and msg in r["error"]
    assert proxy.handle_admin(b"{nope")["ok"] is False
    assert proxy.sched.link("obs/1/2") == before          # nothing changed on error
    # A link served by another shard: this shard stays silent.
    assert proxy.handle_admin(json.dumps({"op": "set_profile", "link": "act/2/2",
                                          "profile": new}).encode()) is None


def test_trace_file(tmp_path):
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    trace = tmp_path / "trace.csv"
    with DelayProxy(mk_links()[1:2], ProxyConfig(RUN, trace_path=trace), clock=clock, bus=bus):
        for k in range(5):
            bus.publish(wire.raw_key(RUN, "obs", 1),
                        wire.pack(RUN, "obs", 1, k, clock.now_ns(), [0.0]))
        time.sleep(0.15)
    rows = trace.read_text().splitlines()
    assert rows[0] == "link,seq,send_s,target_s,actual_s,error_ms"
    assert len(rows) == 6
    for k, row in enumerate(rows[1:]):
        link, seq, send, target, actual, err = row.split(",")
        assert link == "obs/1/3" and int(seq) == k
        assert float(target) - float(send) == pytest.approx(0.03, abs=1e-6)
        assert 0.0 <= float(err) < 1000.0


def test_time_scale_shrinks_wall_delay():
    """At time scale 10 a 0.5 s scenario delay is 50 ms of wall clock."""
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=10.0)
    links = parse_links([{"kind": "obs", "src": 1, "dst": 2,
                          "profile": {"kind": "constant", "value": 0.5}}], base_dir=None, seed=1)
    got = []
    bus.subscribe(wire.link_expr(RUN), lambda k, p: got.append(time.time_ns()))
    with DelayProxy(links, ProxyConfig(RUN), clock=clock, bus=bus):
        t_wall = time.time_ns()
        bus.publish(wire.raw_key(RUN, "obs", 1), wire.pack(RUN, "obs", 1, 0, clock.now_ns(), [0.]))
        time.sleep(0.2)
    assert len(got) == 1
    assert 0.049 <= (got[0] - t_wall) * 1e-9 < 0.3  # 50 ms, not 500 ms; loose above (load)


def test_the_release_thread_beats_every_tenth_of_a_second_idle_or_waiting(tmp_path):
    """The heartbeat (mascore.status) comes from the release thread, at least every
    BEAT_NS: with no traffic, and while it waits for a release 0.6 s away; the
    release is still on time (the wait is cut into slices, not lengthened)."""
    from mascore.status import NodeStatus, read_beat

    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = parse_links([{"kind": "obs", "src": 1, "dst": 2,
                          "profile": {"kind": "constant", "value": 0.6}}], base_dir=None, seed=1)
    got = []
    bus.subscribe(wire.link_expr(RUN), lambda k, p: got.append(time.time_ns()))
    status = NodeStatus(tmp_path / "netem.json", "netem")
    beats: list[tuple[int, str]] = []

    def beat():
        status.beat()
        beats.append((time.monotonic_ns(), threading.current_thread().name))

    try:
        with DelayProxy(links, ProxyConfig(RUN), clock=clock, bus=bus, beat=beat):
            time.sleep(0.35)                                  # idle: nothing scheduled
            idle = len(beats)
            t_wall = time.time_ns()
            bus.publish(wire.raw_key(RUN, "obs", 1),
                        wire.pack(RUN, "obs", 1, 0, clock.now_ns(), [0.]))
            time.sleep(0.8)
        assert read_beat(tmp_path / "netem.json")[1] == status.count == len(beats)
    finally:
        status.close()
    assert {name for _, name in beats} == {"netem-release"}
    assert idle >= 3
    gaps = [(b - a) * 1e-9 for (a, _), (b, _) in zip(beats, beats[1:])]
    # 0.1 s at most on an idle host; loose above for a loaded one, far below the 0.6 s wait
    assert max(gaps) < 0.3, max(gaps)
    assert len(got) == 1 and 0.599 <= (got[0] - t_wall) * 1e-9 < 0.7

def test_rerun_recording(tmp_path):
    """Target and achieved delay per link, and counters, land in a Rerun .rrd file."""
    import pathlib
    import subprocess
    import sys

    from netem.proxy import RerunSink

    rrd = tmp_path / "netem.rrd"
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    sink = RerunSink("mas", "rec-test", save=rrd)
    with DelayProxy(mk_links()[1:2], ProxyConfig(RUN, stats_period=0.1), clock=clock,
                    bus=bus, rerun=sink):
        for k in range(5):
            bus.publish(wire.raw_key(RUN, "obs", 1),
                        wire.pack(RUN, "obs", 1, k, clock.now_ns(), [0.0]))
            time.sleep(0.02)
        time.sleep(0.2)
    exe = pathlib.Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(exe), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=60).stdout
    for path in ("target_delay", "achieved_delay", "counters"):
        assert f"/netem/link/obs_1_3/{path} " in out
    # the counters are one vector entity, not an entity each
    for path in ("in", "out", "reordered", "dropped_overflow"):
        assert f"/netem/link/obs_1_3/{path} " not in out
    assert '"rec-test"' in out


def test_overflow_is_counted_and_logged(caplog):
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = parse_links([{"kind": "obs", "src": 1, "dst": 2, "queue_limit": 3,
                          "profile": {"kind": "constant", "value": 5.0}}], base_dir=None, seed=1)
    with caplog.at_level("WARNING", logger="netem.proxy"):
        with DelayProxy(links, ProxyConfig(RUN), clock=clock, bus=bus) as proxy:
            for k in range(10):
                bus.publish(wire.raw_key(RUN, "obs", 1),
                            wire.pack(RUN, "obs", 1, k, clock.now_ns(), [0.0]))
            snap = proxy.publish_stats()
    st = snap["links"]["obs/1/2"]
    assert st["held"] == 3 and st["dropped_overflow"] == 7
    assert any("obs/1/2: 7 messages dropped on overflow" in r.message for r in caplog.records)


def test_stress_scenario_generation(tmp_path):
    """The scenario `netem stress` writes for its proxies parses back to the same links."""
    import tomllib

    from netem.config import parse_config
    from netem.stress import _scenario_toml, parse_profile_spec

    (tmp_path / "tr.csv").write_text("0,0.1\n5,0.3\n")
    spec = json.dumps({"kind": "sum", "terms": [{"kind": "sin", "amp": 0.01, "omega": 3.0},
                                                {"kind": "trace", "file": str(tmp_path / "tr.csv")}]})
    for prof in (parse_profile_spec("sin:0.05,0.02,3"), parse_profile_spec("constant:11"),
                 parse_profile_spec("cos:1,0.5,2,0.25"), parse_profile_spec(spec)):
        cfg = parse_config(tomllib.loads(_scenario_toml(3, prof, 500.0, 10.0)))
        assert [l.name for l in cfg.links] == ["obs/0/1", "obs/1/2", "obs/2/3"]
        for t in (0.0, 1.3, 4.0):
            assert cfg.links[1].profile.tau(t) == pytest.approx(prof.tau(t))
        assert cfg.publish_hz == 500.0


@pytest.mark.parametrize("spec, msg", [
    ("sin:1,2", "--profile: expected"),
    ("constant:x", "--profile: numbers expected"),
    ("{bad json", "--profile: not JSON"),
    ('{"kind": "sin", "amp": 1}', "--profile.omega: required"),
])
def test_stress_profile_spec_errors(spec, msg):
    from mascore.errors import ConfigError
    from netem.stress import parse_profile_spec

    with pytest.raises(ConfigError, match="^" + msg.replace(".", r"\.")):
        parse_profile_spec(spec)


# --------------------------------------------------------------------------- set_link


class ManualNet:
    """A proxy on the in-process bus with an injected wall clock, driven step by step.

    Nothing runs in the background: raw messages reach the proxy through the
    bus' subscription, and :meth:`advance` releases what is due at each 1 ms
    step (through the proxy's own publish path), so every time is exact.
    """

    def __init__(self, links, all_links=None, shard=(0, 1)):
        self.wall = 1_700_000_000 * 10**9
        self.clock = ScenarioClock(epoch_ns=self.wall, scale=1.0, wall_ns=lambda: self.wall)
        self.bus = MemoryBus()
        self.proxy = DelayProxy(links, ProxyConfig(RUN, shard=shard), clock=self.clock,
                                bus=self.bus, all_links=all_links)
        self.proxy._declare_publishers()
        self.bus.subscribe(wire.raw_expr(RUN), self.proxy.handle_raw)
        self.got = []  # (link key, wall ns, envelope)
        self.bus.subscribe(wire.link_expr(RUN), lambda k, p: self.got.extend(
            (wire.link_key(RUN, kind, src, dst), self.wall, wire.decode(item))
            for kind, src, dst, item in wire.deliveries(k, p)))
        self.seq = {}

    def admin(self, req):
        return self.proxy.handle_admin(json.dumps(req).encode())

    def advance(self, dt_ns, step_ns=1_000_000):
        end = self.wall + dt_ns
        while self.wall < end:
            self.wall = min(end, self.wall + step_ns)
            self.proxy._publish(self.proxy.sched.due(self.clock.now_ns()))

    def send(self, n, src=1, period_ns=1_000_000):
        """``n`` messages from ``src``; returns their send times (scenario ns) by seq."""
        sent = {}
        for _ in range(n):
            q = self.seq.get(src, 0)
            self.seq[src] = q + 1
            sent[q] = self.clock.now_ns()
            self.bus.publish(wire.raw_key(RUN, "obs", src),
                             wire.pack(RUN, "obs", src, q, sent[q], [0.0]))
            self.advance(period_ns)
        return sent

    def take(self, link="obs/1/2"):
        kind, src, dst = link.split("/")
        key = wire.link_key(RUN, kind, int(src), int(dst))
        mine = [(t, env) for k, t, env in self.got if k == key]
        self.got = [g for g in self.got if g[0] != key]
        return mine


def two_links():
    return parse_links([
        {"kind": "obs", "src": 1, "dst": 2, "seed": 3,
         "profile": {"kind": "constant", "value": 0.05}},
        {"kind": "obs", "src": 1, "dst": 3, "profile": {"kind": "constant", "value": 0.01}},
    ], base_dir=None, seed=5)


def test_set_link_every_key_takes_effect():
    net = ManualNet(two_links())
    name = "obs/1/2"

    def set_link(table):
        r = net.admin({"op": "set_link", "link": name, "table": table})
        assert r["ok"], r
        assert r["shard"] == "0/1" and r["link"] == net.proxy.sched.link(name).to_table()
        return r["link"]

    # loss: every message lost; the other link of the same sender is untouched.
    tab = set_link({"loss": {"model": "bernoulli", "p": 1.0}})
    assert tab["loss"] == {"model": "bernoulli", "p": 1.0}
    assert tab["profile"] == {"kind": "constant", "value": 0.05} and tab["seed"] == 3
    net.send(20)
    net.advance(200_000_000)
    assert net.take() == [] and len(net.take("obs/1/3")) == 20
    # duplicate (and loss back to none with null): every message twice.
    tab = set_link({"loss": None, "duplicate": 1.0})
    assert "loss" not in tab and tab["duplicate"] == 1.0
    net.send(10)
    net.advance(200_000_000)
    assert sorted(env.seq for _, env in net.take()) == sorted(list(range(20, 30)) * 2)
    # profile and jitter: delays 0.2 s +- 10 ms, not all the same.
    set_link({"duplicate": None, "profile": {"kind": "constant", "value": 0.2},
              "jitter": {"dist": "uniform", "scale": 0.01}})
    sent = net.send(50)
    net.advance(500_000_000)
    d = [(t - net.clock.wall_of(sent[env.seq])) * 1e-9 for t, env in net.take()]
    assert len(d) == 50 and all(0.19 - 1e-3 <= x <= 0.21 + 1e-3 for x in d)
    assert max(d) - min(d) > 0.005
    # ordering: 0.3 + 0.3 sin 20 t falls at up to 6 s/s, so over one period (0.31 s)
    # messages overtake under exact and keep their order under fifo.
    set_link({"jitter": None, "profile": {"kind": "sin", "offset": 0.3, "amp": 0.3,
                                          "omega": 20.0}})
    net.send(400)
    net.advance(10**9)
    exact = [env.seq for _, env in net.take()]
    assert len(exact) == 400 and exact != sorted(exact)
    reordered = net.proxy.sched.state(name).reordered
    assert reordered > 0
    tab = set_link({"ordering": "fifo"})
    assert tab["ordering"] == "fifo"
    net.send(400)
    net.advance(10**9)
    fifo = [env.seq for _, env in net.take()]
    assert len(fifo) == 400 and fifo == sorted(fifo)
    assert net.proxy.sched.state(name).reordered == reordered
    # queue_limit: at most 3 held.
    set_link({"ordering": None, "queue_limit": 3, "profile": {"kind": "constant", "value": 1.0}})
    net.send(10)
    assert net.proxy.sched.state(name).held == 3
    net.advance(2 * 10**9)
    assert len(net.take()) == 3
    # seed: the loss stream restarts from it, exactly as a fresh link with that seed.
    tab = set_link({"queue_limit": None, "seed": 99, "loss": {"model": "bernoulli", "p": 0.5},
                    "profile": {"kind": "constant", "value": 0.0}})
    assert tab["seed"] == 99 and "queue_limit" not in tab
    net.send(200)
    net.advance(10_000_000)
    first = net.seq[1] - 200
    kept = sorted(env.seq - first for _, env in net.take())
    fresh = Scheduler([net.proxy.sched.link(name)])
    want = [q for q in range(200) if fresh.offer(name, q, 0, 0)]
    assert kept == want and 60 < len(want) < 140
    # The same seed given again restarts the stream; no seed keeps it going.
    set_link({"seed": 99})
    net.send(200)
    net.advance(10_000_000)
    assert sorted(env.seq - first - 200 for _, env in net.take()) == want
    set_link({"duplicate": 0.0})
    net.send(200)
    net.advance(10_000_000)
    nxt = [q - 200 for q in range(200, 400) if fresh.offer(name, q, 0, 0)]
    assert sorted(env.seq - first - 400 for _, env in net.take()) == nxt != want
    # Counters were kept across all of it.
    st = net.proxy.snapshot()["links"][name]
    assert st["in"] == net.seq[1] == 1490
    assert st["duplicated"] == 10 and st["dropped_overflow"] == 7
    assert st["dropped_loss"] == 20 + 2 * (200 - len(want)) + (200 - len(nxt))
    # get reports the new table.
    assert net.admin({"op": "get"})["links"][0] == net.proxy.sched.link(name).to_table()


ALLOWED = "profile, semantics, ordering, jitter, loss, duplicate, seed, queue_limit"


@pytest.mark.parametrize("req, error", [
    ({"table": {"colour": "red"}},
     f"table.colour: unknown key (allowed: {ALLOWED})"),
    ({"table": {"loss": {"model": "bernoulli", "p": 1.5}}},
     "table.loss.p: must be a probability in [0, 1], got 1.5"),
    ({"table": {"loss": {"model": "gilbert", "p_gb": 0.1}}}, "table.loss.p_bg: required"),
    ({"table": {"jitter": {"dist": "pareto", "scale": 0.1}}}, "table.jitter.shape: required"),
    ({"table": {"jitter": {"dist": "normal", "scale": 0.1, "shape": 2}}},
     "table.jitter.shape: unknown key (allowed: dist, scale, cap)"),
    ({"table": {"ordering": "lifo"}}, "table.ordering: must be one of exact, fifo, got 'lifo'"),
    ({"table": {"duplicate": "often"}}, "table.duplicate: must be a finite number, got 'often'"),
    ({"table": {"seed": -1}}, "table.seed: must be >= 0, got -1"),
    ({"table": {"queue_limit": 0}}, "table.queue_limit: must be >= 1, got 0"),
    ({"table": {"profile": {"kind": "sin", "offset": 1, "amp": 1, "omega": "x"}}},
     "table.profile.omega: must be a finite number, got 'x'"),
    ({"table": {"profile": None}},
     "table.profile: cannot be null (only ordering, jitter, loss, duplicate, queue_limit "
     "can be reset to their default)"),
    ({"table": {"seed": None}}, "table.seed: cannot be null"),
    ({"table": {"kind": "act"}},
     "table.kind: cannot be changed (kind, src and dst name the link)"),
    ({"table": {"dst": 3}}, "table.dst: cannot be changed"),
    # A good key before a bad one: nothing of it is applied either.
    ({"table": {"duplicate": 0.5, "loss": {"model": "bernoulli", "p": 0.9}, "queue_limit": 0}},
     "table.queue_limit: must be >= 1, got 0"),
    ({"table": "loss=0.1"}, "table: must be a table, got 'loss=0.1'"),
    ({}, "table: required"),
    ({"table": {}, "profile": {}}, "profile: unknown key (allowed: op, link, table)"),
    ({"link": None, "table": {}}, 'link: required, e.g. "obs/2/4"'),
    ({"link": "obs/9/9", "table": {}}, "link: no link 'obs/9/9' in this scenario"),
])
def test_set_link_errors_change_nothing(req, error):
    net = ManualNet(two_links(), all_links=two_links())
    name = "obs/1/2"
    net.admin({"op": "set_link", "link": name,
               "table": {"loss": {"model": "bernoulli", "p": 0.5}, "duplicate": 0.2}})
    net.send(50)
    st = net.proxy.sched.state(name)
    before = (st.spec, st.imp, st.fifo, st.limit, st.profile_tau, net.proxy.snapshot()["links"])
    full = {"op": "set_link", "link": name, **req}
    if full["link"] is None:
        del full["link"]
    r = net.admin(full)
    assert r == {"ok": False, "error": error} or (
        r["ok"] is False and r["error"].startswith(error) and set(r) == {"ok", "error"})
    assert "\n" not in r["error"]
    after = (st.spec, st.imp, st.fifo, st.limit, st.profile_tau, net.proxy.snapshot()["links"])
    assert after[:5] == before[:5] and after[0] is before[0] and after[1] is before[1]
    assert after[5] == before[5]
    # The random streams did not move either: the next messages are lost as before.
    ref = ManualNet(two_links())
    ref.admin({"op": "set_link", "link": name,
               "table": {"loss": {"model": "bernoulli", "p": 0.5}, "duplicate": 0.2}})
    ref.send(50)
    a, b = net.send(100), ref.send(100)
    assert a.keys() == b.keys()
    net.advance(10**9)
    ref.advance(10**9)
    assert ([env.seq for _, env in net.take()] == [env.seq for _, env in ref.take()])


def test_set_link_other_shard_is_silent_and_set_profile_still_works():
    links = two_links()
    net = ManualNet(links[:1], all_links=links, shard=(0, 2))
    assert net.admin({"op": "set_link", "link": "obs/1/3", "table": {"duplicate": 0.1}}) is None
    other = ManualNet(links[1:], all_links=links, shard=(1, 2))
    assert other.admin({"op": "set_link", "link": "obs/9/9", "table": {}}) is None
    r = net.admin({"op": "set_profile", "link": "obs/1/2",
                   "profile": {"kind": "constant", "value": 0.02}})
    assert r["ok"] and r["link"]["profile"] == {"kind": "constant", "value": 0.02}
    sent = net.send(5)
    net.advance(100_000_000)
    got = net.take()
    assert [t - net.clock.wall_of(sent[env.seq]) for t, env in got] == [20_000_000] * 5


@pytest.mark.parametrize("kw, msg", [
    ({"run_id": "a/b"}, "run_id: must be a non-empty key chunk (no '/', '*', '?', '#', '$' or space), got 'a/b'"),
    ({"shard": (2, 2)}, "shard: must be (K, N) with 0 <= K < N, got (2, 2)"),
    ({"rate_hz": 0}, "rate_hz: must be a positive number, got 0"),
    ({"stats_period": -1.0}, "stats_period: must be a positive number, got -1.0"),
    ({"horizon": 0}, "horizon: must be a positive number or None, got 0"),
    ({"max_bytes": 0}, "max_bytes: must be a positive integer, got 0"),
    ({"spin_ns": -5}, "spin_ns: must be None or an integer in 0..100000000, got -5"),
    ({"receive": "poll"}, "receive: must be one of callback, channel, got 'poll'"),
])
def test_proxy_config_refusals_name_the_field(kw, msg):
    from mascore.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        ProxyConfig(**{"run_id": RUN, **kw})
    assert str(e.value) == msg


def test_admin_queryable_on_the_bus_and_shards():
    """The admin queryable is declared on any Bus; only the serving shard answers a set."""
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = mk_links()
    with DelayProxy(links[:2], ProxyConfig(RUN, shard=(0, 2)), clock=clock, bus=bus,
                    all_links=links), \
         DelayProxy(links[2:], ProxyConfig(RUN, shard=(1, 2)), clock=clock, bus=bus,
                    all_links=links):
        gets = [json.loads(r) for r in bus.query(wire.admin_key(RUN))]
        assert sorted(g["shard"] for g in gets) == ["0/2", "1/2"]
        req = {"op": "set_profile", "link": "act/2/2",
               "profile": {"kind": "constant", "value": 0.5}}
        (r,) = [json.loads(r) for r in bus.query(wire.admin_key(RUN), json.dumps(req).encode())]
        assert r["ok"] and r["shard"] == "1/2"
    assert bus.query(wire.admin_key(RUN)) == []              # stopped: undeclared
