"""Rerun logging: the daemon's and the monitor's entity paths land in one recording."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agentd import rrlog
from agentd.daemon import AgentRuntime
from agentd.model import build_agent
from agentd.monitor import Monitor
from agentd_testlib import PAPER_A, agent_wiring, paper_gains_a
from scenario import load_scenario
from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock

EPOCH = 9_000_000_000_000
RERUN = str(Path(sys.executable).with_name("rerun"))


class FakeWall:
    def __init__(self, ns):
        self.ns = ns

    def __call__(self):
        return self.ns

    def sleep(self, s):
        self.ns += int(round(s * 1e9))


def _entities(path: Path) -> tuple[set[str], set[str]]:
    out = subprocess.run([RERUN, "rrd", "print", str(path)], capture_output=True, text=True,
                         check=True).stdout
    ents = set(re.findall(r" - (/\S+) - data columns", out))
    rec_ids = set(re.findall(r'Recording,\s+"mas",\s+"([^"]+)"', out))
    return ents, rec_ids


def test_scalar_batch_groups_by_path():
    sb = rrlog.ScalarBatch()
    sb.add_vector("a/x", 0.5, [1.0, 2.0])
    sb.add("a/y", 0.5, 3.0)
    sb.add_vector("a/x", 1.0, [4.0, 5.0])
    assert len(sb) == 5
    # a vector is one entity, a tuple per row
    assert sb._data["a/x"] == ([0.5, 1.0], [(1.0, 2.0), (4.0, 5.0)])
    assert sb._data["a/y"] == ([0.5], [3.0])
    # a row of another width, or a scalar on a vector path, is dropped and counted
    sb.add_vector("a/x", 1.5, [1.0, 2.0, 3.0])
    sb.add("a/x", 2.0, 1.0)
    sb.add_vector("a/y", 2.0, [1.0])
    assert sb.dropped == 3 and len(sb) == 5


def test_agent_entries_paths():
    aux = {"x": np.zeros(3), "y": np.zeros(2), "xi": np.zeros(2), "u": np.zeros(1),
           "u_applied": np.zeros(1), "age_0": np.array([6.2]), "age_act": np.array([0.5]),
           "stale_0": np.array([1.0])}
    aux["stale_10"] = np.array([0.0])
    aux["stale_2"] = np.array([1.0])
    entries = rrlog.agent_entries(4, aux, 0.12)
    paths = [p for p, _ in entries]
    assert paths == ["agent/4/output/0", "agent/4/output/1", "agent/4/state", "agent/4/observer",
                     "agent/4/input", "agent/4/applied_input", "agent/4/link_age/0",
                     "agent/4/link_age/act", "agent/4/link_stale", "agent/4/tick_lateness_ms"]
    v = dict(entries)
    assert v["agent/4/state"] == (0.0, 0.0, 0.0) and v["agent/4/link_age/0"] == 6.2
    # the stale flags in the order of their sources, numerically
    assert v["agent/4/link_stale"] == (1.0, 1.0, 0.0)
    assert rrlog.stale_sources(["10", "0", "2"]) == ["0", "2", "10"]


@pytest.mark.slow
def test_daemon_and_monitor_write_one_recording(tmp_path):
    scn = load_scenario(PAPER_A)
    dt = 0.05
    wall = FakeWall(EPOCH)
    clock = ScenarioClock(EPOCH, 1.0, wall)
    bus = MemoryBus()
    rec_a = rrlog.open_recording("run-42", save=str(tmp_path / "agent1.rrd"))
    logger = rrlog.BackgroundLogger(rec_a, interval=0.05)
    model = build_agent(scn, 1, paper_gains_a(), dt)
    rt = AgentRuntime(model, bus, clock, agent_wiring(scn, "r42", dt), logger, sleep=wall.sleep)
    rt.subscribe()
    rec_m = rrlog.open_recording("run-42", save=str(tmp_path / "monitor.rrd"))
    rec_l = rrlog.open_recording("run-42", save=str(tmp_path / "live.rrd"))
    mon = Monitor(scn, "r42", clock, rec_m, live=rec_l)
    bus.subscribe("mas/r42/tel/*", mon.on_tel)
    # the leader's state and the agent's own command arrive through their links
    lead = build_agent(scn, 0, None, dt)
    ls = lead.initial_state()
    for k in range(40):
        ls, out = lead.step(k * dt, ls, [])
        for ob in out:
            if ob.kind == "obs":
                bus.publish(wire.link_key("r42", "obs", 0, 1),
                            wire.pack("r42", "obs", 0, k, int(k * dt * 1e9), ob.x))
            else:
                bus.publish(wire.tel_key("r42", 0),
                            wire.pack("r42", "tel", 0, k, int(k * dt * 1e9), ob.x, ob.aux))
        bus.publish(wire.link_key("r42", "act", 1, 1),
                    wire.pack("r42", "act", 1, k, int(k * dt * 1e9), [0.01]))
        rt.run_loop(max_ticks=1)
        mon.process()
    rt.flush_telemetry()
    mon.result()                                      # the last rows, flushed to Rerun
    logger.close()
    rec_m.flush()
    rec_l.flush()
    st = rt.stats()
    assert st["rerun"]["records"] == 20 and st["rerun"]["dropped"] == 0
    assert st["rerun"]["samples"] == 20 * 14    # 10 state/io scalars, 2 ages, 2 stale flags
    ents, ids = _entities(tmp_path / "agent1.rrd")
    want = {f"/agent/1/{p}" for p in ("output/0", "output/1", "state", "observer", "input",
                                       "applied_input", "link_age/0", "link_age/act",
                                       "link_stale", "tick_lateness_ms")}
    assert want == {e for e in ents if e.startswith("/agent/1/")} and ids == {"run-42"}
    ents, ids = _entities(tmp_path / "monitor.rrd")
    assert {"/monitor/tracking_error/1", "/monitor/tracking_norm/1",
            "/monitor/observer_error/1"} <= ents
    assert not any(e.startswith("/monitor/tracking_error/1/") for e in ents)
    assert ids == {"run-42"}
    # the monitor logs every agent's series too, from the telemetry (run_cluster.sh
    # starts the agents without Rerun logging of their own)
    assert {"/agent/1/output/0", "/agent/1/state", "/agent/0/output/1"} <= ents
    # the live view's stream: one vector entity per plot, nothing else
    ents, ids = _entities(tmp_path / "live.rrd")
    assert ents - {"/__properties"} == {"/live/output/0", "/live/output/1", "/live/tracking_norm",
                    "/live/observer_error"} and ids == {"run-42"}
