"""The proxy's logic on the in-process bus (real wall clock, no network)."""

from __future__ import annotations

import json
import threading
import time

import msgpack
import pytest

from netem import wire
from netem.bus import MemoryBus
from netem.clock import ScenarioClock
from netem.links import parse_links
from netem.proxy import DelayProxy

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
        bus.subscribe(f"mas/{RUN}/link/**", self.cb)

    def cb(self, key, payload):
        t = time.time_ns()
        with self.lock:
            self.got.append((key, t, payload))


def test_delays_fanout_and_malformed_input():
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = mk_links()
    rx = Receiver(bus, clock)
    stats = []
    bus.subscribe(wire.stats_key(RUN, 0), lambda k, p: stats.append(msgpack.unpackb(p)))
    with DelayProxy(links, run_id=RUN, clock=clock, bus=bus, stats_period=0.2) as proxy:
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
    # On time to the host's scheduling (loose: a loaded 2-core host; the amplitude is 40 ms).
    assert sorted(late)[len(late) // 2] < 20_000_000 and max(late) < 1_000_000_000
    st = proxy.snapshot()
    rej = st["rejected"]
    assert rej["not_msgpack"] == 30 and rej["wrong_run"] == 30 and rej["bad_sender"] == 30
    assert rej["future_time"] == 30 and rej["oversize"] == 1
    assert st["bad_keys"] == 30
    assert st["links"]["obs/1/2"]["malformed"] == 121
    assert st["links"]["obs/1/2"]["malformed_by_reason"]["not_msgpack"] == 30
    assert st["links"]["act/2/2"]["malformed"] == 0
    assert stats and stats[-1]["links"]["obs/1/2"]["out"] == 30
    assert "obs/1/2" in summary and "rejected:" in summary


def test_admin_get_and_set_profile():
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = mk_links()
    proxy = DelayProxy(links[:2], run_id=RUN, clock=clock, bus=bus, all_links=links,
                       shard=(0, 2))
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
        ({"op": "explode"}, "op: must be get or set_profile"),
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
    with DelayProxy(mk_links()[1:2], run_id=RUN, clock=clock, bus=bus, trace_path=trace):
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
    bus.subscribe(f"mas/{RUN}/link/**", lambda k, p: got.append(time.time_ns()))
    with DelayProxy(links, run_id=RUN, clock=clock, bus=bus):
        t_wall = time.time_ns()
        bus.publish(wire.raw_key(RUN, "obs", 1), wire.pack(RUN, "obs", 1, 0, clock.now_ns(), [0.]))
        time.sleep(0.2)
    assert len(got) == 1
    assert 0.049 <= (got[0] - t_wall) * 1e-9 < 0.3  # 50 ms, not 500 ms; loose above (load)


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
    with DelayProxy(mk_links()[1:2], run_id=RUN, clock=clock, bus=bus, rerun=sink,
                    stats_period=0.1):
        for k in range(5):
            bus.publish(wire.raw_key(RUN, "obs", 1),
                        wire.pack(RUN, "obs", 1, k, clock.now_ns(), [0.0]))
            time.sleep(0.02)
        time.sleep(0.2)
    exe = pathlib.Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(exe), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=60).stdout
    for path in ("target_delay", "achieved_delay", "in", "out", "reordered", "dropped_overflow"):
        assert f"/netem/link/obs_1_3/{path} " in out
    assert '"rec-test"' in out


def test_overflow_is_counted_and_logged(caplog):
    bus = MemoryBus()
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    links = parse_links([{"kind": "obs", "src": 1, "dst": 2, "queue_limit": 3,
                          "profile": {"kind": "constant", "value": 5.0}}], base_dir=None, seed=1)
    with caplog.at_level("WARNING", logger="netem.proxy"):
        with DelayProxy(links, run_id=RUN, clock=clock, bus=bus) as proxy:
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
    from netem.errors import ConfigError
    from netem.stress import parse_profile_spec

    with pytest.raises(ConfigError, match="^" + msg.replace(".", r"\.")):
        parse_profile_spec(spec)
