"""The proxy's faults on the in-process bus with an injected wall clock: the scenario's
schedule on the proxy's own path, the admin op ``fault``, the announcements, ``instance``."""

from __future__ import annotations

import json

import pytest

from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock
from netem.admin import admin_request
from mascore.errors import ConfigError
from netem.faultplan import Announcements
from scenario.faults import check_faults, parse_faults
from scenario.links import parse_links
from netem.proxy import DelayProxy, ProxyConfig

RUN = "tf"
MS = 1_000_000
NS = 1_000_000_000


def links():
    return parse_links([
        {"kind": "obs", "src": 1, "dst": 2, "profile": {"kind": "constant", "value": 0.05}},
        {"kind": "obs", "src": 1, "dst": 3, "profile": {"kind": "constant", "value": 0.01}},
    ], base_dir=None, seed=5)


def faults(*tables):
    return check_faults(parse_faults(list(tables)), [l.name for l in links()], (0, 1, 2, 3))


class Net:
    """A proxy on the in-process bus, its wall clock injected and stepped by 1 ms."""

    def __init__(self, mine=None, shard=(0, 1), fs=(), start_s=0.0):
        self.wall = 1_700_000_000 * NS
        self.clock = ScenarioClock(epoch_ns=self.wall - int(start_s * NS), scale=1.0,
                                   wall_ns=lambda: self.wall)
        self.bus = MemoryBus()
        self.said = []
        all_links = links()
        self.proxy = DelayProxy(mine if mine is not None else all_links,
                                ProxyConfig(RUN, shard=shard), clock=self.clock, bus=self.bus,
                                all_links=all_links, faults=fs, announce=self.said.append)
        self.proxy._declare_publishers()
        self.bus.subscribe(wire.raw_expr(RUN), self.proxy.handle_raw)
        self.got = []
        self.bus.subscribe(wire.link_expr(RUN), lambda k, p: self.got.extend(
            (f"{kind}/{src}/{dst}", wire.decode(item).t_ns)
            for kind, src, dst, item in wire.deliveries(k, p)))
        self.seq = 0

    def admin(self, req):
        return self.proxy.handle_admin(json.dumps(req).encode())

    def run(self, seconds, period_ns=10 * MS):
        """Send a sample from agent 1 every period and release what is due, 1 ms steps."""
        end = self.wall + int(seconds * NS)
        while self.wall < end:
            now = self.clock.now_ns()
            if now % period_ns == 0:
                self.bus.publish(wire.raw_key(RUN, "obs", 1),
                                 wire.pack(RUN, "obs", 1, self.seq, now, [0.0]))
                self.seq += 1
            self.wall += MS
            self.proxy._publish(self.proxy.sched.due(self.clock.now_ns()))

    def sent(self, link):
        return [t for name, t in self.got if name == link]


OUTAGE = {"kind": "outage", "links": ["obs/1/2"], "start": 1.0, "stop": 2.0}


def test_the_scenarios_outage_on_the_proxys_path():
    net = Net(fs=faults(OUTAGE))
    net.run(3.0)
    s12 = net.sent("obs/1/2")
    assert not [t for t in s12 if 0.95 * NS <= t < 2 * NS]      # by send and release time
    # 300 sent (0 .. 2.99 s), 296 due by 3 s, 105 of them sent or due in the outage
    assert len(s12) == 296 - 105 and len(net.sent("obs/1/3")) == 300
    snap = net.proxy.snapshot()
    assert snap["links"]["obs/1/2"]["fault_dropped"] == 105
    assert snap["links"]["obs/1/3"]["fault_dropped"] == 0
    assert snap["instance"] == net.proxy.instance and "-" in snap["instance"]
    assert "fault_dropped 105" in net.proxy.summary_table()


def test_admin_fault_adds_to_the_running_schedule():
    net = Net()
    net.run(0.5)
    r = net.admin({"op": "fault", "fault": OUTAGE})
    assert r == {"ok": True, "shard": "0/1", "fault": OUTAGE, "index": 0,
                 "label": "outage obs/1/2 [1, 2)", "links": ["obs/1/2"]}
    r = net.admin({"op": "fault", "fault": {"kind": "partition", "agents": [3],
                                            "start": 2.5, "stop": 2.6}})
    assert r["ok"] and r["index"] == 1 and r["links"] == ["obs/1/3"]
    net.run(2.5)
    assert not [t for t in net.sent("obs/1/2") if 0.95 * NS <= t < 2 * NS]
    assert not [t for t in net.sent("obs/1/3") if 2.49 * NS <= t < 2.6 * NS]
    st = net.proxy.snapshot()["links"]
    assert st["obs/1/2"]["fault_dropped"] == 105 and st["obs/1/3"]["fault_dropped"] == 11


@pytest.mark.parametrize("req, error", [
    ({"fault": {"kind": "outage", "links": ["obs/9/9"], "start": 1, "stop": 2}},
     "fault.links[0]: obs/9/9 is not a link of the scenario"),
    ({"fault": {"kind": "outage", "links": ["obs/1/2"], "start": 2, "stop": 1}},
     "fault.stop: must be > start (2), got 1"),
    ({"fault": {"kind": "blackout"}},
     "fault.kind: must be one of kill, hang, outage, partition, profile, loss, got 'blackout'"),
    ({"fault": {"kind": "loss", "links": ["obs/1/2"], "start": 1, "stop": 2, "p": 2}},
     "fault.p: must be a probability in [0, 1], got 2.0"),
    ({"fault": {"kind": "kill", "target": "netem", "at": 5}},
     "fault.kind: a kill is the supervisor's (a process fault); netem takes outage, "
     "partition, profile or loss"),
    ({"fault": {"kind": "outage", "links": ["obs/1/2"], "start": 0.1, "stop": 0.2}},
     "fault.stop: the window [0.1, 0.2) is over (scenario time now 0.500 s)"),
    ({"fault": "outage"}, "fault: must be a table, got 'outage'"),
    ({}, "fault: required (a [[faults]] table as JSON)"),
    ({"fault": {}, "link": "obs/1/2"}, "link: unknown key (allowed: op, fault)"),
])
def test_admin_fault_errors_are_one_line_and_change_nothing(req, error):
    net = Net()
    net.run(0.5)
    r = net.admin({"op": "fault", **req})
    assert r == {"ok": False, "error": error}
    assert net.proxy.sched.faults == [] and net.proxy.next_fault_index() == 0
    net.run(1.0)
    assert net.proxy.snapshot()["links"]["obs/1/2"]["fault_dropped"] == 0


def test_admin_fault_with_shards():
    """A valid fault: every shard serving one of its links answers; an invalid one: shard 0."""
    ls = links()
    n0, n1 = Net(mine=ls[:1], shard=(0, 2)), Net(mine=ls[1:], shard=(1, 2))
    req = {"op": "fault", "fault": OUTAGE}
    assert n0.admin(req)["links"] == ["obs/1/2"] and n1.admin(req) is None
    bad = {"op": "fault", "fault": {"kind": "outage", "links": ["obs/9/9"], "start": 1,
                                    "stop": 2}}
    assert n0.admin(bad)["ok"] is False and n1.admin(bad) is None


def test_scenario_faults_and_index_of_an_added_one():
    net = Net(fs=faults(OUTAGE, {"kind": "kill", "target": "agent2", "at": 1.0}))
    assert [f.kind for f in net.proxy.sched.faults] == ["outage"]   # kills: the supervisor's
    r = net.admin({"op": "fault", "fault": {**OUTAGE, "links": ["obs/1/3"]}})
    assert r["index"] == 2


def test_announcements_begin_and_end_once_and_a_late_start():
    fs = faults(OUTAGE, {"kind": "profile", "links": ["obs/1/3"], "at": 1.5,
                         "profile": {"kind": "constant", "value": 0.2}})
    a = Announcements(fs)
    assert [b.text for b in a.due(int(1.0 * NS))] == ["fault 0 begins: outage obs/1/2 [1, 2)"]
    assert a.due(int(1.0 * NS)) == [] and a.next_t() == 1.5
    assert [b.text for b in a.due(5 * NS)] == ["fault 1 begins: profile obs/1/3 @1.5",
                                               "fault 0 ends: outage obs/1/2 [1, 2)"]
    assert a.next_t() is None and len(a) == 0
    # a netem (re)started at 1.7 s: both faults are in effect, only the end is news
    late = Announcements(fs)
    assert late.skip_past(1.7) == ["fault 0 in effect since t = 1 s: outage obs/1/2 [1, 2)",
                                   "fault 1 in effect since t = 1.5 s: profile obs/1/3 @1.5"]
    assert [b.edge for b in late.due(10 * NS)] == ["ends"]


def test_a_restarted_proxy_announces_what_is_in_effect():
    net = Net(fs=faults(OUTAGE), start_s=1.5)
    net.proxy._skip_past_boundaries()
    assert net.said == ["fault 0 in effect since t = 1 s: outage obs/1/2 [1, 2)"]


def test_admin_request_fault():
    table = '{"kind": "outage", "links": ["obs/1/2"], "start": 1, "stop": 2}'
    assert admin_request("fault", table) == {"op": "fault", "fault": json.loads(table)}
    for bad in (("fault",), ("fault", "{"), ("fault", table, "x")):
        with pytest.raises(ConfigError) as e:
            admin_request(*bad)
        assert "\n" not in str(e.value) and str(e.value).startswith("fault: ")


def test_fault_events_in_the_log_and_in_rerun(tmp_path):
    """The fault thread (real clock): each begin and end announced once, at its time, and
    logged to Rerun at events/faults.  "At its time": never before it, and late by no
    more than 10 times what a plain thread's wake-up for a wall-clock target is late
    meanwhile (taken as at least 1 ms).  Checked by breaking the fault thread to wait
    50 ms past each boundary: it fails."""
    import pathlib
    import subprocess
    import sys
    import time

    from netem.rerunsink import RerunSink
    from test_proxy import PlainSleeper

    rrd = tmp_path / "netem.rrd"
    sink = RerunSink("mas", "rec-faults", save=rrd)
    clock = ScenarioClock(epoch_ns=time.time_ns(), scale=1.0)
    said = []
    fs = faults({"kind": "outage", "links": ["obs/1/2"], "start": 0.3, "stop": 0.6})
    with DelayProxy(links(), ProxyConfig(RUN, stats_period=0.2), clock=clock, bus=MemoryBus(),
                    rerun=sink, faults=fs,
                    announce=lambda s: said.append((clock.now(), s))):
        floor = PlainSleeper(n=40, period_s=0.025, lead_s=0.05)   # 0.05 .. 1.025 s
        floor.start()
        time.sleep(1.0)
        floor.join(10.0)
    assert [s for _, s in said] == ["fault 0 begins: outage obs/1/2 [0.3, 0.6) (t = 0.3 s)",
                                    "fault 0 ends: outage obs/1/2 [0.3, 0.6) (t = 0.6 s)"]
    assert len(floor.late) == floor.n
    bound = 10 * max(floor.median_ns(), 1_000_000) * 1e-9
    late = (said[0][0] - 0.3, said[1][0] - 0.6)
    assert min(late) >= 0.0 and max(late) < bound, (late, floor.median_ns())
    exe = pathlib.Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(exe), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=60).stdout
    assert "/events/faults" in out
