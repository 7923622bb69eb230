"""Faults in a real netem process over real Zenoh sessions: the scenario's outage in
scenario time, and the admin op ``fault`` over the real queryable (and ``netem admin``)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from mascore import wire
from mascore.logfmt import node_lines
from scenario.faults import check_faults, dropped, link_cuts, parse_faults
from test_zenoh_integration import SCENARIO, ask, net, wait_stats  # noqa: F401 (the fixture)

pytestmark = pytest.mark.multiprocess

NS = 1_000_000_000
START, STOP = 6.0, 6.5            # the outage, scenario seconds
OUTAGE = f"""
[[faults]]
kind = "outage"
links = ["obs/1/2"]
start = {START}
stop = {STOP}
"""


def sleep_until(net, t_s):
    dt = t_s - net.now_ns() * 1e-9
    if dt > 0:
        time.sleep(dt)


def publish(net, t_from, t_to, period=0.005):
    """Agent 1's samples, each stamped with its scenario send time, from t_from to t_to."""
    pub = net.sess.declare_publisher(wire.raw_key(net.run, "obs", 1))
    time.sleep(0.2)
    sleep_until(net, t_from)
    sent = {}
    k = 0
    while net.now_ns() < t_to * NS:
        t = net.now_ns()
        pub.put(wire.pack(net.run, "obs", 1, k, t, [float(k)]))
        sent[k] = t
        k += 1
        time.sleep(period)
    pub.undeclare()
    return sent


def delivered(net, name):
    kind, src, dst = name.split("/")
    key = wire.link_key(net.run, kind, int(src), int(dst))
    with net.lock:
        return {wire.decode(p).seq for k, _, p in net.got if k == key}


def test_outage_in_scenario_time_drops_exactly_its_messages(net):
    """Sent in [6, 6.5) or due in [6, 6.5) (send time + tau(send time), netem's own
    arithmetic in scenario ns): dropped, whatever the wall clock did; obs/1/3, the same
    messages' other link, loses none; netem says when the fault begins and ends, once.
    netem is given the epoch once it is ready, so that a slow start-up does not eat the
    time before the outage; what is left, from the epoch to its first stats, must fit
    in the 5 s before the outage's last second, a guard against a hang only.  Checked
    by breaking netem run to sleep 6 s after the epoch before it starts the proxy: it
    fails."""
    net.scn.write_text(SCENARIO + OUTAGE)
    p = net.start_netem(wait_epoch=True)
    up = net.now_ns() * 1e-9
    assert up < START - 1.0, f"netem took until t = {up:.1f} s after the epoch to serve"
    sent = publish(net, max(up, START - 1.0), STOP + 1.0)
    time.sleep(0.8)                                    # the largest delay is 0.5 s
    spec = net.links["obs/1/2"]
    cuts = link_cuts(check_faults(parse_faults([{"kind": "outage", "links": ["obs/1/2"],
                                                  "start": START, "stop": STOP}]),
                                  list(net.links), (0, 1, 2, 3)), "obs/1/2")
    lost = set()
    for q, t in sent.items():
        rel = t + int(spec.profile.tau(t * 1e-9) * 1e9)       # as netem computes it
        if dropped(cuts, t * 1e-9, rel * 1e-9, 1.0):
            lost.add(q)
    assert len(lost) > 50 and any(sent[q] < START * NS for q in lost)   # by release too
    assert delivered(net, "obs/1/2") == set(sent) - lost
    assert delivered(net, "obs/1/3") == set(sent)
    links = wait_stats(net, lambda l: l["obs/1/2"]["fault_dropped"] == len(lost))
    assert links["obs/1/3"]["fault_dropped"] == 0
    rc, out, err = net.stop_netem(p)
    assert rc == 0, err
    begins = [l for l in node_lines(out) if "fault 0 begins" in l]
    ends = [l for l in node_lines(out) if "fault 0 ends" in l]
    assert begins == ["netem: fault 0 begins: outage obs/1/2 [6, 6.5) (t = 6 s)"]
    assert ends == ["netem: fault 0 ends: outage obs/1/2 [6, 6.5) (t = 6.5 s)"]
    assert "fault_dropped" in out                     # the exit summary's fault line


def test_admin_fault_over_the_queryable(net):
    p = net.start_netem()
    # a bad table: a one-line error, netem carries on
    (r,) = ask(net, {"op": "fault", "fault": {"kind": "outage", "links": ["obs/1/9"],
                                              "start": 1, "stop": 2}})
    assert r == {"ok": False, "error": "fault.links[0]: obs/1/9 is not a link of the scenario"}
    (r,) = ask(net, {"op": "fault", "fault": {"kind": "loss", "links": ["obs/1/2"],
                                              "start": 1, "stop": 2, "p": "half"}})
    assert r["ok"] is False and "\n" not in r["error"] and r["error"].startswith("fault.p: ")
    # netem admin: exit 1, the refusal printed as the reply
    cmd = [sys.executable, "-m", "netem.cli", "admin", "--run-id", net.run, "--connect",
           net.ep, "fault", '{"kind": "outage", "links": ["obs/1/2"], "start": 5}']
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 1, res.stderr
    assert json.loads(res.stdout) == {"ok": False, "error": "fault.stop: required"}
    # a good one, a second from now: its messages are dropped, the rest delivered
    a = round(net.now_ns() * 1e-9 + 1.5, 1)
    table = {"kind": "outage", "links": ["obs/1/2"], "start": a, "stop": a + 0.3}
    (r,) = ask(net, {"op": "fault", "fault": table})
    assert r["ok"] and r["label"] == f"outage obs/1/2 [{a:g}, {a + 0.3:g})" and r["index"] == 0
    sent = publish(net, a - 0.5, a + 0.8)
    time.sleep(0.8)
    tau = net.links["obs/1/2"].profile.tau
    cuts = ((a, a + 0.3, 1.0),)
    lost = {q for q, t in sent.items()
            if dropped(cuts, t * 1e-9, (t + int(tau(t * 1e-9) * 1e9)) * 1e-9, 1.0)}
    assert len(lost) > 30
    assert delivered(net, "obs/1/2") == set(sent) - lost
    assert delivered(net, "obs/1/3") == set(sent)
    assert p.poll() is None
    rc, out, err = net.stop_netem(p)
    assert rc == 0, err
    assert any(ln.startswith(f"netem: fault 0 begins: outage obs/1/2 [{a:g}, {a + 0.3:g})")
               for ln in node_lines(out)), out
