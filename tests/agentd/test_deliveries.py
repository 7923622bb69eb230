"""Deliveries judged on time: the agent's count of bundles that missed their tick, netem's
count of samples that reached it after the instant that should have released them, and the
bundle's release stamp on the wire."""

from __future__ import annotations

import msgpack
import pytest

from agentd.daemon import AgentRuntime
from agentd.model import build_agent
from agentd.runtime_stats import delivery_stats
from agentd_testlib import PAPER_A, agent_wiring, paper_gains_a
from scenario import load_scenario
from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock
from mascore.errors import WireError
from scenario.links import LinkSpec
from scenario.profiles import Constant
from netem.scheduler import Scheduler

RUN = "dl"
EPOCH = 1_000_000_000_000
DT = 0.05            # scenario s per tick at time scale 10 and 200 Hz


class Wall:
    def __init__(self, ns: int) -> None:
        self.ns = ns

    def __call__(self) -> int:
        return self.ns


def _obs(t_ns: int) -> bytes:
    return wire.pack(RUN, "obs", 0, 1, t_ns, [1.0, 0.5])


@pytest.fixture()
def agent():
    scn = load_scenario(PAPER_A)
    wall = Wall(EPOCH)
    clock = ScenarioClock(EPOCH, 10.0, wall)
    rt = AgentRuntime(build_agent(scn, 1, paper_gains_a(), DT), MemoryBus(), clock,
                      agent_wiring(scn, RUN, DT))
    rt.subscribe()
    return rt, wall


def _deliver(rt, wall, release_ns: int, arrive_ns: int) -> None:
    """A bundle released at scenario ``release_ns`` that arrives at scenario ``arrive_ns``."""
    wall.ns = EPOCH + arrive_ns // 10
    rt.bus.publish(wire.in_key(RUN, 1), wire.pack_bundle([("obs", 0, _obs(release_ns - 10**9))],
                                                         release_ns))


def test_a_bundle_that_arrives_after_its_tick_is_counted_with_its_wait(agent):
    rt, wall = agent
    dt = rt.dt_ns                                       # 50 ms scenario, 5 ms wall
    g = 100 * dt + dt // 2                              # released half a tick before tick 101
    _deliver(rt, wall, g, g + dt // 4)                  # on time: before tick 101
    _deliver(rt, wall, g + 2 * dt, g + 2 * dt + dt // 2 + 10)  # 10 ns after tick 103: waits one
    _deliver(rt, wall, g + 4 * dt, g + 4 * dt + 2 * dt)        # two ticks late
    d = delivery_stats(rt)
    obs = d["links"]["obs_0"]
    assert obs["n"] == 3 and obs["missed"] == 2
    assert obs["added_s"] == pytest.approx(3 * DT) and obs["max_added_s"] == pytest.approx(2 * DT)
    assert d["slack_ms"] == pytest.approx(2.5)          # half a tick of wall clock at 200 Hz
    # release -> arrival in wall ms: dt/4, dt/2 + 10 ns, 2 dt (scale 10)
    assert d["wall_ms"]["n"] == 3 and d["wall_ms"]["max"] == pytest.approx(10.0, abs=1e-3)
    assert rt.counter_aux(None)["ctr_missed"][0] == 2.0
    # what missed waits for the tick after its arrival: take_inbox keeps it from tick 103
    assert rt.stats()["deliveries"]["links"]["obs_0"]["missed"] == 2


def test_unstamped_deliveries_are_not_judged(agent):
    rt, wall = agent
    wall.ns = EPOCH + 10**9
    rt.bus.publish(wire.in_key(RUN, 1), wire.pack_bundle([("obs", 0, _obs(9 * 10**9))]))
    assert rt.counters["obs_0"].accepted == 1
    assert delivery_stats(rt)["links"]["obs_0"]["n"] == 0


def test_the_release_stamp_round_trips_and_bad_stamps_are_refused():
    items = [("obs", 0, b"x"), ("act", 1, b"y")]
    assert wire.unpack_bundle_at(wire.pack_bundle(items, 12345)) == (12345, items)
    assert wire.unpack_bundle_at(wire.pack_bundle(items)) == (None, items)
    assert wire.unpack_bundle(wire.pack_bundle(items, 7)) == items
    with pytest.raises(WireError, match="release instant"):
        wire.unpack_bundle_at(msgpack.packb([-5, ["obs", 0, b"x"]], use_bin_type=True))
    with pytest.raises(WireError):
        wire.unpack_bundle_at(msgpack.packb([True, ["obs", 0, b"x"]], use_bin_type=True))
    full = wire.pack_bundle([("obs", 0, b"x")] * wire.MAX_BUNDLE, 1)
    assert len(wire.unpack_bundle(full)) == wire.MAX_BUNDLE
    with pytest.raises(WireError):
        wire.unpack_bundle(wire.pack_bundle([("obs", 0, b"x")] * (wire.MAX_BUNDLE + 1), 1))


def _paper_sched(tau: float, grid_ns: int = 100_000_000, offset: int = 25_000_000):
    lk = LinkSpec(kind="obs", src=0, dst=1, profile=Constant(tau), semantics="paper")
    return Scheduler([lk], rate_hz=10.0, grid_ns=grid_ns, grid_offset_ns=offset), lk.name


def test_netem_counts_a_paper_sample_that_missed_its_release_instant():
    s, name = _paper_sched(0.5)
    ms = 1_000_000
    # samples every 100 ms, on time: the grid releases each one
    for k in range(10):
        s.offer(name, f"p{k}", k * 100 * ms, k * 100 * ms)
        s.due(k * 100 * ms + 25 * ms)
    st = s.stats()[name]
    assert st["late_in"] == 0
    # sample 10 (sent at 1.0 s) is due at 1.525 s (1.525 - 0.5 >= 1.0); it arrives at 1.7 s,
    # after that instant and the next (1.625): two instants of staleness
    for k in range(10, 17):
        s.due(k * 100 * ms + 25 * ms)
    s.offer(name, "late", 1000 * ms, 1700 * ms)
    st = s.stats()[name]
    assert st["late_in"] == 1
    assert st["late_in_added_s"] == pytest.approx(0.2) and st["late_in_max_ms"] == pytest.approx(200)
    # an old sample that no instant would have released now (a newer one went out) is not late
    s.offer(name, "older", 150 * ms, 1750 * ms)
    assert s.stats()[name]["late_in"] == 1


def test_netem_counts_a_network_message_offered_after_its_release_time():
    lk = LinkSpec(kind="act", src=1, dst=1, profile=Constant(0.1), semantics="network")
    s = Scheduler([lk], rate_hz=10.0)
    ms = 1_000_000
    s.offer(lk.name, "a", 0, 50 * ms)            # due at 100 ms: on time
    s.offer(lk.name, "b", 100 * ms, 230 * ms)    # due at 200 ms, offered at 230 ms
    st = s.stats()[lk.name]
    assert st["late_in"] == 1 and st["late_in_max_ms"] == pytest.approx(30)


def test_the_offline_simulation_is_never_late():
    """The prediction delivers on time by construction: its scheduler counts nothing late."""
    from agentd.simulate import config_from_scenario, simulate

    scn = load_scenario(PAPER_A)
    res = simulate(scn, paper_gains_a(), config_from_scenario(scn, duration=20.0, time_scale=20.0))
    netem = res.stats["netem"]
    assert len(netem) == len(scn.links) and all(c["out"] > 0 for c in netem.values())
    assert all(c["late_in"] == 0 for c in netem.values())


def test_the_release_to_arrival_figures_are_a_bounded_ring(agent, monkeypatch):
    import agentd.runtime as runtime

    rt, wall = agent
    monkeypatch.setattr(runtime, "HOP_KEEP", 4)
    rt2 = AgentRuntime(rt.model, MemoryBus(), rt.clock, rt.wiring)
    rt2.subscribe()
    dt = rt2.dt_ns
    for k in range(10):
        g = (100 + 2 * k) * dt + dt // 2
        _deliver(rt2, wall, g, g + (k + 1) * 10_000)    # k + 1 us of wall clock at scale 10
    assert len(rt2.delivery_wall_ns) == 4
    assert sorted(rt2.delivery_wall_ns) == [7_000, 8_000, 9_000, 10_000]   # the newest four
    assert delivery_stats(rt2)["links"]["obs_0"]["n"] == 10
