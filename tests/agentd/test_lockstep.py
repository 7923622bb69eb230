"""The followers stepped by layout groups (agentd.lockstep) against the agent-by-agent
driver (Follower.step, the daemon's): every output of a run is the same, bit for bit."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from agentd.lockstep import mode_segments
from agentd.model import build_agent
from agentd.simulate import SimConfig, simulate
from agentd_testlib import HOMOGENEOUS, PAPER_A, homogeneous_gains, paper_gains_a
from design.transforms import with_ordering
from scenario import load_scenario
from scenario.faults import check_faults, parse_faults
from scenario.links import JitterSpec, LossSpec
from scenario.profiles import Constant


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def assert_identical(fast, slow) -> None:
    assert list(fast.agents) == list(slow.agents)
    for i, tr in slow.agents.items():
        ft = fast.agents[i]
        assert same_bits(ft.t, tr.t), i
        assert list(ft.series) == list(tr.series), i          # the names, in order
        for name, v in tr.series.items():
            assert same_bits(ft.series[name], v), (i, name)
    for i in slow.tracking:
        assert same_bits(fast.tracking[i], slow.tracking[i]), i
        assert same_bits(fast.observer[i], slow.observer[i]), i
    assert list(fast.links) == list(slow.links)
    for name, lt in slow.links.items():
        for f in ("t", "target", "achieved"):
            assert same_bits(getattr(fast.links[name], f), getattr(lt, f)), (name, f)

    def strip(d):
        d = json.loads(json.dumps(d, default=str))
        d.get("counters", {}).pop("simulation", None)
        d.pop("simulation", None)
        return d

    assert json.dumps(strip(fast.summary)) == json.dumps(strip(slow.summary))
    assert json.dumps(strip(fast.stats)) == json.dumps(strip(slow.stats))


def both(scn, gains, cfg):
    fast = simulate(scn, gains, cfg)
    slow = simulate(scn, gains, dataclasses.replace(cfg, lockstep=False))
    return fast, slow


@pytest.fixture(scope="module")
def scn_a():
    return load_scenario(PAPER_A)


def _network(scn):
    return scn.replace(links=tuple(lk.replace(semantics="network") for lk in scn.links))


CASES = {
    "paper": lambda a: a,
    "network-exact": _network,
    "network-fifo": lambda a: with_ordering(_network(a), "fifo"),
    "impaired": lambda a: _network(a).replace(links=tuple(
        lk.replace(jitter=JitterSpec(dist="normal", scale=0.01),
                   loss=LossSpec(model="bernoulli", p=0.05), duplicate=0.05)
        for lk in a.links)),
    "paper-loss": lambda a: a.replace(links=tuple(
        lk.replace(loss=LossSpec(model="bernoulli", p=0.1)) for lk in a.links)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_lockstep_is_the_agent_by_agent_run(scn_a, case):
    fast, slow = both(CASES[case](scn_a), paper_gains_a(),
                      SimConfig(duration=12.0, record_links=True))
    assert_identical(fast, slow)


def test_lockstep_wire_transport_and_other_rates(scn_a):
    for cfg in (SimConfig(duration=4.0, transport="wire", record_links=True),
                SimConfig(duration=6.0, tick_hz=300.0, publish_hz=100.0),
                SimConfig(duration=6.0, time_scale=2.0)):
        assert_identical(*both(scn_a, paper_gains_a(), cfg))


def test_lockstep_with_network_faults_and_stale_links(scn_a):
    scn = scn_a.replace(links=tuple(lk.replace(profile=Constant(0.0123), semantics="network")
                                    for lk in scn_a.links))
    tables = [{"kind": "outage", "links": ["obs/0/1"], "start": 1.0, "stop": 2.5},
              {"kind": "loss", "links": ["act/1/1"], "start": 0.5, "stop": 3.0, "p": 0.5},
              {"kind": "profile", "links": ["obs/1/2"], "at": 2.0,
               "profile": {"kind": "constant", "value": 0.3}},
              {"kind": "partition", "agents": [3], "start": 1.5, "stop": 2.5},
              {"kind": "kill", "target": "router", "at": 3.0, "down": 0.4},
              {"kind": "kill", "target": "netem", "at": 3.6, "down": 0.3}]
    fs = check_faults(parse_faults(tables), [lk.name for lk in scn.links], (0, *scn.ids))
    scn = scn.replace(faults=fs)
    # a short max_age: samples go stale during the outage and the cuts
    scn = scn.replace(runtime=dataclasses.replace(scn.runtime, max_age=0.2))
    for scn in (scn, _staggered(scn)):
        fast, slow = both(scn, paper_gains_a(), SimConfig(duration=5.0, tick_hz=100.0,
                                                          publish_hz=50.0, record_links=True))
        assert_identical(fast, slow)
    assert any(n for m in slow.stats["model"].values() for n in m["stale_ticks"].values())


def test_lockstep_with_disturbances_switching_inside_a_tick():
    h = load_scenario(HOMOGENEOUS)
    fs = tuple(dataclasses.replace(f, disturbance=dataclasses.replace(
        f.disturbance, start=1.0021, stop=3.5)) for f in h.followers)
    h = h.replace(followers=fs)
    assert_identical(*both(h, homogeneous_gains(), SimConfig(duration=5.0)))


def test_mode_segments_are_the_steps_branches():
    h = load_scenario(HOMOGENEOUS)
    f = dataclasses.replace(h.followers[0], disturbance=dataclasses.replace(
        h.followers[0].disturbance, start=1.0021, stop=3.5))
    h = h.replace(followers=(f, *h.followers[1:]))
    a = build_agent(h, f.id, homogeneous_gains(), 0.005, 2)
    segs = mode_segments(a, 5_000_000, 1000)
    assert [m for _, m in segs] == [0, 2, 1, 0]          # off, split, on, off
    assert [k for k, _ in segs] == [0, 200, 201, 700]


def _staggered(scn):
    return scn.replace(runtime=dataclasses.replace(scn.runtime, publication="staggered"))


@pytest.mark.parametrize("rates", [(200.0, 100.0), (300.0, 100.0)])
def test_staggered_publication_is_the_agent_by_agent_run(scn_a, rates):
    tick_hz, publish_hz = rates
    every = round(tick_hz / publish_hz)
    for scn, gains in ((_staggered(scn_a), paper_gains_a()),
                       (_staggered(CASES["impaired"](scn_a)), paper_gains_a()),
                       (_staggered(load_scenario(HOMOGENEOUS)), homogeneous_gains())):
        cfg = SimConfig(duration=6.0, tick_hz=tick_hz, publish_hz=publish_hz, record_links=True)
        fast, slow = both(scn, gains, cfg)
        assert_identical(fast, slow)
        dt = 1.0 / tick_hz
        for i, tr in fast.agents.items():     # agent i publishes on the ticks k = i mod every
            k = np.rint(tr.t / dt).astype(int)
            assert len(k) and set(k % every) == {i % every}, i
    # one layout, several phases: the homogeneous followers are split into phase groups
    aligned = simulate(load_scenario(HOMOGENEOUS), homogeneous_gains(), SimConfig(duration=6.0))
    staggered = simulate(_staggered(load_scenario(HOMOGENEOUS)), homogeneous_gains(),
                         SimConfig(duration=6.0))
    assert set(aligned.agents) == set(staggered.agents)
    assert any(not same_bits(aligned.agents[i].t, staggered.agents[i].t) for i in aligned.agents)
