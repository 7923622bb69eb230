"""The monitor: errors at the follower's sample time, delays against the profiles,
counters, and the process writing its summary on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from agentd.model import build_agent
from agentd.monitor import Monitor
from agentd_testlib import PAPER_A, paper_gains_a
from agentd.summary import validate_summary
from scenario import load_scenario
from mascore import wire
from mascore.clock import ScenarioClock
from mascore.logfmt import parse_line

RUN = "mon"
EPOCH = 7_000_000_000_000
AGENTD = str(Path(sys.executable).with_name("agentd"))


class FakeWall:
    def __init__(self, ns):
        self.ns = ns

    def __call__(self):
        return self.ns


@pytest.fixture()
def setup():
    scn = load_scenario(PAPER_A)
    wall = FakeWall(EPOCH)
    mon = Monitor(scn, RUN, ScenarioClock(EPOCH, 1.0, wall))
    return scn, wall, mon


def _tel(src, seq, t, x, aux, run=RUN):
    return wire.pack(run, "tel", src, seq, int(round(t * 1e9)), x, aux)


def test_errors_use_the_exactly_propagated_leader(setup):
    scn, wall, mon = setup
    A0, C0 = scn.leader.A, scn.leader.C
    x0 = np.array([1.0, 0.8])
    wall.ns = EPOCH + 3_000_000_000
    mon.on_tel(wire.tel_key(RUN, 0), _tel(0, 0, 2.0, x0, {"x": x0, "y": C0 @ x0}))
    y, xi = np.array([0.3, -0.1]), np.array([0.9, 0.2])
    mon.on_tel(wire.tel_key(RUN, 1), _tel(1, 0, 2.37, [0.3, -0.1, 0.0],
                                          {"x": [0.3, -0.1, 0.0], "y": y, "xi": xi}))
    assert mon.process() == 2
    x0t = expm(A0 * 0.37) @ x0
    t, tn, on = mon.last_error[1]
    assert t == pytest.approx(2.37)
    assert tn == pytest.approx(np.linalg.norm(y - C0 @ x0t), rel=1e-12)
    assert on == pytest.approx(np.linalg.norm(xi - x0t), rel=1e-12)
    s = validate_summary(mon.result())
    a1 = s["agents"]["1"]
    assert a1["samples"] == 1 and a1["final_tracking"] == pytest.approx(tn)


def _excess_monitor(semantics: str):
    """Paper (a) with every link of ``semantics``, a monitor at 20 s that has seen the
    leader's first sample."""
    from design.transforms import with_semantics

    scn = with_semantics(load_scenario(PAPER_A), semantics)
    wall = FakeWall(EPOCH)
    mon = Monitor(scn, RUN, ScenarioClock(EPOCH, 1.0, wall))
    wall.ns = EPOCH + 20_000_000_000
    x0 = scn.leader.x0
    mon.on_tel(wire.tel_key(RUN, 0), _tel(0, 0, 0.0, x0, {"x": x0, "y": x0}))
    return scn, mon


@pytest.mark.parametrize("semantics", ["network", "paper"])
def test_delay_excess_against_the_profile(semantics):
    scn, mon = _excess_monitor(semantics)
    prof = scn.link("obs", 2, 4).profile
    act = scn.link("act", 4, 4).profile
    for k, t in enumerate((10.0, 10.5, 11.0)):
        # a sample sent 7 s ago on obs 2 -> 4 and a command sent 0.6 s ago
        aux = {"x": [0, 0, 0], "y": [0, 0], "xi": [0, 0], "age_2": [7.0], "age_act": [0.6]}
        mon.on_tel(wire.tel_key(RUN, 4), _tel(4, k, t, [0, 0, 0], aux))
    mon.process()
    ex = mon.counters()["delay_excess"]
    if semantics == "network":        # excess = age - tau(t - age)
        want = [7.0 - prof.tau(t - 7.0) for t in (10.0, 10.5, 11.0)]
        wa = [0.6 - act.tau(t - 0.6) for t in (10.0, 10.5, 11.0)]
    else:   # the last release instant: g = t - P + dt/2 (P = 10 ms, the grid half a tick
        #     after the publication ticks), excess = age - tau(g) - (t - g)
        g = [t - 0.0075 for t in (10.0, 10.5, 11.0)]
        want = [7.0 - prof.tau(x) - 0.0075 for x in g]
        wa = [0.6 - act.tau(x) - 0.0075 for x in g]
    assert ex["obs/2/4"]["samples"] == 3
    assert ex["obs/2/4"]["min"] == pytest.approx(min(want))
    assert ex["obs/2/4"]["max"] == pytest.approx(max(want))
    assert ex["act/4/4"]["mean"] == pytest.approx(np.mean(wa))
    assert "obs/2/4" in json.dumps(mon.result()["counters"])


def test_bad_telemetry_is_counted_not_used(setup):
    scn, wall, mon = setup
    x0 = scn.leader.x0
    ok = {"x": [0, 0, 0], "y": [0, 0], "xi": [0, 0]}
    mon.on_tel(wire.tel_key(RUN, 1), _tel(1, 0, 0.0, [0, 0, 0], ok, run="other"))   # wrong run
    mon.on_tel(wire.tel_key(RUN, 1), _tel(2, 0, 0.0, [0, 0, 0, 0], ok))           # sender != key
    mon.on_tel(wire.tel_key(RUN, 1), _tel(1, 0, 0.0, [0, 0], ok))                 # x of n = 2
    mon.on_tel(wire.tel_key(RUN, 9), _tel(9, 0, 0.0, [0], ok))                    # no agent 9
    mon.on_tel(wire.tel_key(RUN, 1), b"junk")
    mon.on_tel(wire.tel_key(RUN, 1), _tel(1, 0, 0.0, [0, 0, 0], {"x": [0, 0, 0]}))  # no y, xi
    mon.on_tel(wire.tel_key(RUN, 1), _tel(1, 1, 0.0, [0, 0, 0], {**ok, "y": [1, 2, 3]}))  # bad y
    mon.process()
    c = mon.counters()["telemetry"]
    r1 = c["agents"]["1"]["rejected"]
    assert r1["wrong_run"] == 1 and r1["bad_sender"] == 1 and r1["bad_dimension"] == 1
    assert r1["not_msgpack"] == 1
    assert c["unknown_keys"]["rejected"]["bad_sender"] == 1
    assert c["agents"]["1"]["unusable"] == 2 and mon.samples == 0
    assert mon.sb.result()["agents"]["1"]["samples"] == 0


def test_sequence_gaps(setup):
    scn, wall, mon = setup
    x0 = scn.leader.x0
    for seq in (0, 1, 4, 3, 5):
        mon.on_tel(wire.tel_key(RUN, 0), _tel(0, seq, 0.01 * seq, x0, {"x": x0, "y": x0}))
    mon.process()
    assert mon.gaps[0] == 1            # seq 2 never came; 3 arriving after 4 is not a gap


def test_silent_intervals(setup):
    """An agent's telemetry stops for longer than SILENT_S: the interval is in the summary."""
    from agentd.monitor import SILENT_S

    scn, wall, mon = setup
    wall.ns = EPOCH + 10_000_000_000      # telemetry from the future is refused
    x0 = scn.leader.x0
    times = [0.01 * k for k in range(10)] + [3.0 + 0.01 * k for k in range(5)] + [3.02 + SILENT_S]
    for seq, t in enumerate(times):
        mon.on_tel(wire.tel_key(RUN, 0), _tel(0, seq, t, x0, {"x": x0, "y": x0}))
    mon.process()
    silent = mon.counters()["telemetry"]["agents"]["0"]["silent"]
    assert silent == [[0.09, 3.0]]      # 3.04 -> 3.52 is not longer than SILENT_S


def test_monitor_of_model_telemetry(setup):
    """Telemetry as the daemon publishes it: the errors are the model's own y - y0."""
    scn, wall, mon = setup
    dt = 0.05
    lead = build_agent(scn, 0, None, dt)
    f = build_agent(scn, 3, paper_gains_a(), dt)
    sl, sf = lead.initial_state(), f.initial_state()
    seq = {0: 0, 3: 0}
    for k in range(40):
        t = k * dt
        wall.ns = EPOCH + int(t * 1e9)
        for i, (m, st) in ((0, (lead, sl)), (3, (f, sf))):
            st, out = m.step(t, st, [])
            for ob in out:
                if ob.kind == "tel":
                    mon.on_tel(wire.tel_key(RUN, i), wire.pack(RUN, "tel", i, seq[i],
                                                               int(round(t * 1e9)), ob.x, ob.aux))
                    seq[i] += 1
        mon.process()
    t_last, tn, on = mon.last_error[3]
    assert t_last == pytest.approx(38 * dt)
    # reference: the follower's output at 38 dt (re-run) against x0(38 dt)
    ref = f.initial_state()
    for k in range(38):
        ref, _ = f.step(k * dt, ref, [])
    x0 = expm(scn.leader.A * 38 * dt) @ scn.leader.x0
    assert tn == pytest.approx(np.linalg.norm(f.output(ref) - scn.leader.C @ x0), rel=1e-9)
    assert on == pytest.approx(np.linalg.norm(ref.xi - x0), rel=1e-9)


def _port(offset):
    return 20000 + (os.getpid() * 7 + offset) % 20000


@pytest.mark.multiprocess
@pytest.mark.slow
def test_monitor_process_writes_summary_on_sigterm(tmp_path):
    from mascore.bus import ZenohBus, open_router

    ep = f"tcp/127.0.0.1:{_port(23)}"
    run = f"m{os.getpid()}"
    summary = tmp_path / "summary.json"
    router = open_router([ep])
    try:
        epoch = time.time_ns()
        proc = subprocess.Popen(
            [AGENTD, "monitor", str(PAPER_A), "--run-id", run, "--epoch-ns", str(epoch),
             "--connect", ep, "--summary", str(summary)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.time() + 20
            raw = proc.stdout.readline()
            line = parse_line(raw)
            assert line[1:3] == ("INFO", "monitor") and line.text.startswith("up ("), \
                raw + proc.stderr.read()
            scn = load_scenario(PAPER_A)
            with ZenohBus(connect=(ep,)) as bus:
                for i in (0, 2):            # routes first: a fresh publisher drops its first puts
                    bus.declare_publisher(wire.tel_key(run, i))
                time.sleep(0.5)
                for k in range(20):
                    t = (time.time_ns() - epoch) * 1e-9
                    x0 = expm(scn.leader.A * t) @ scn.leader.x0
                    bus.publish(wire.tel_key(run, 0), _tel(0, k, t, x0, {"x": x0, "y": x0}, run))
                    bus.publish(wire.tel_key(run, 2), _tel(
                        2, k, t, [0, 0, 0, 0], {"x": [0] * 4, "y": [0, 0], "xi": list(x0)}, run))
                    bus.publish(wire.tel_key(run, 2), b"\x00bad")
                    time.sleep(0.02)
                time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=max(1, deadline - time.time()))
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        router.close()
    assert proc.returncode == 0, err
    s = validate_summary(json.loads(summary.read_text()))
    a2 = s["agents"]["2"]
    assert a2["samples"] == 20
    assert a2["final_observer"] == pytest.approx(0.0, abs=1e-6)   # xi = x0 at its own time
    assert a2["final_tracking"] > 0.5                              # y = 0 while y0 ~ (1.x, 0.x)
    tel = s["counters"]["telemetry"]["agents"]["2"]
    assert tel["accepted"] == 20 and tel["rejected"]["not_msgpack"] >= 15


def test_attach_on_a_bus_counts_bad_input_and_handler_errors_apart(setup, caplog):
    from mascore.bus import MemoryBus

    scn, wall, mon = setup
    bus = MemoryBus()
    subs = mon.attach(bus)
    tok = bus.declare_token(wire.alive_key(RUN, 2))
    x0 = scn.leader.x0
    bus.publish(wire.tel_key(RUN, 0), _tel(0, 0, 0.0, x0, {"x": x0, "y": x0}))
    bus.publish(wire.tel_key(RUN, 0), b"\xc1")                              # not msgpack
    bus.publish(wire.stats_key(RUN, 0), b"\xc1")                            # undecodable
    bus.publish(wire.stats_key(RUN, 1), b"\x93\x01\x02\x03")               # not a map
    bus.publish(wire.stats_key(RUN, 0), msgpack_map({"shard": "0/1"}))
    tok.close()
    # a bug in the monitor itself: not a rejection of the sender's message
    def broken():
        raise ZeroDivisionError("bug")

    mon.clock = ScenarioClock(EPOCH, 1.0, broken)
    with caplog.at_level("ERROR", logger="agentd.monitor"):
        for k in (1, 2):
            bus.publish(wire.tel_key(RUN, 0), _tel(0, k, 0.0, x0, {"x": x0, "y": x0}))
    c = mon.counters()
    tel0 = c["telemetry"]["agents"]["0"]
    assert tel0["accepted"] == 1 and tel0["rejected"]["not_msgpack"] == 1
    assert sum(tel0["rejected"].values()) == 1
    assert c["telemetry"]["handler_errors"] == 2
    assert sum("handler_errors" in r.message for r in caplog.records) == 1
    assert c["netem"]["undecodable"] == 2 and c["netem"]["shards"] == {"0": {"shard": "0/1"}}
    assert c["alive"]["2"]["joins"] == 1 and c["alive"]["2"]["left"] is not None
    for s in subs:
        s.close()


def msgpack_map(d):
    import msgpack

    return msgpack.packb(d, use_bin_type=True)


def test_delay_excess_of_a_staggered_follower_is_against_its_last_release():
    """A follower publishing on the odd ticks (t = k P + dt): the last release instant
    before its sample is k P + dt/2, a quarter of a period later than for an even one."""
    scn, mon = _excess_monitor("paper")
    prof = scn.link("obs", 2, 4).profile
    ts = (10.005, 10.505, 11.005)
    for k, t in enumerate(ts):
        aux = {"x": [0, 0, 0], "y": [0, 0], "xi": [0, 0], "age_2": [7.0]}
        mon.on_tel(wire.tel_key(RUN, 4), _tel(4, k, t, [0, 0, 0], aux))
    mon.process()
    ex = mon.counters()["delay_excess"]["obs/2/4"]
    want = [7.0 - prof.tau(t - 0.0025) - 0.0025 for t in ts]
    assert ex["samples"] == 3
    assert ex["min"] == pytest.approx(min(want)) and ex["max"] == pytest.approx(max(want))
