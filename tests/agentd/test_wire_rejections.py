"""Every wire rejection reason, through the daemon's receive path: counted, dropped,
never reaching the model."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from agentd.daemon import AgentRuntime
from agentd.model import build_agent
from agentd_testlib import PAPER_A, agent_wiring, paper_gains_a
from scenario import load_scenario
from mascore import wire
from mascore.bus import MemoryBus
from mascore.clock import ScenarioClock

RUN = "rj"
EPOCH = 1_000_000_000_000


class FakeWall:
    def __init__(self, ns: int) -> None:
        self.ns = ns

    def __call__(self) -> int:
        return self.ns


def _good(**over):
    d = {"v": wire.VERSION, "run": RUN, "k": "obs", "src": 0, "seq": 5, "t": 9_000_000_000,
         "x": [1.0, 0.5]}
    d.update(over)
    return d


def _pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def _without(field):
    d = _good()
    del d[field]
    return _pack(d)


# now = 10 s scenario time (t of the good message: 9 s)
CASES = {
    "oversize": _pack(_good(x=[0.0] * 20000)),
    "not_msgpack": b"\xc1\xc1\xc1",
    "not_map": _pack([1, 2, 3]),
    "missing_field": _without("t"),
    "bad_version": _pack(_good(v=99)),
    "wrong_run": _pack(_good(run="another-run")),
    "bad_kind": _pack(_good(k="act")),                    # an act message on an obs link
    "bad_sender": _pack(_good(src=4)),                    # agent 4's state on the 0 -> 1 link
    "bad_seq": _pack(_good(seq=-1)),
    "bad_time": _pack(_good(t=9.5)),
    "future_time": _pack(_good(t=12_000_000_000)),        # 2 s ahead of the receiver
    "stale_time": _pack(_good(t=-55_000_000_000)),        # 65 s old
    "bad_vector": _pack(_good(x=[1.0, "a"])),
    "bad_dimension": _pack(_good(x=[1.0, 0.5, 0.2])),
    "non_finite": _pack(_good(x=[1.0, math.nan])),
}


@pytest.fixture()
def runtime():
    scn = load_scenario(PAPER_A)
    dt = 0.05
    model = build_agent(scn, 1, paper_gains_a(), dt)        # in-links: obs 0, obs 4; act 1
    wall = FakeWall(EPOCH + 10_000_000_000)                 # scale 1: t = 10 s
    bus = MemoryBus()
    rt = AgentRuntime(model, bus, ScenarioClock(EPOCH, 1.0, wall), agent_wiring(scn, RUN, dt))
    rt.subscribe()
    for k in range(200):                                    # bring the model to t = 10 s
        rt.tick(k)
    rt.k = 200
    return rt, bus


def test_cases_cover_every_reason():
    # bad_bundle is the bundle key's own reason: test_bundles_are_validated_item_by_item
    assert set(CASES) | {"bad_bundle"} == set(wire.REJECT_REASONS)


def test_bundles_are_validated_item_by_item(runtime):
    rt, bus = runtime
    key = wire.in_key(RUN, 1)
    good_obs = _pack(_good())
    good_act = _pack(_good(k="act", src=1, x=[0.25]))
    bus.publish(key, wire.pack_bundle([("obs", 0, good_obs), ("act", 1, good_act)]))
    assert rt.counters["obs_0"].accepted == 1 and rt.counters["act_1"].accepted == 1
    assert len(rt.take_inbox()) == 2
    # not a bundle, an item for no in-link of agent 1, an item whose envelope lies
    bus.publish(key, b"\xc1")
    bus.publish(key, _pack({"not": "a list"}))
    bus.publish(key, wire.pack_bundle([("obs", 3, good_obs)]))
    bus.publish(key, wire.pack_bundle([("obs", 4, good_obs)]))      # src 0 inside
    assert rt.counters["bundle"].rejected["bad_bundle"] == 2
    assert rt.counters["bundle"].rejected["bad_sender"] == 1
    assert rt.counters["obs_4"].rejected["bad_sender"] == 1
    assert rt.take_inbox() == []
    assert rt.handler_errors == 0


@pytest.mark.parametrize("reason", sorted(CASES))
def test_each_reason_is_counted_and_dropped(runtime, reason):
    rt, bus = runtime
    before = rt.state.copy()
    bus.publish(wire.link_key(RUN, "obs", 0, 1), CASES[reason])
    c = rt.counters["obs_0"]
    assert c.rejected[reason] == 1
    assert c.total_rejected == 1 and c.accepted == 0
    assert rt.take_inbox() == []
    rt.tick(200)
    assert rt.state.sample_t_ns == before.sample_t_ns == [-1, -1]
    assert np.all(rt.state.aw == 0)
    assert rt.stats()["wire"]["rejected"][reason] == 1


def test_good_message_reaches_the_model(runtime):
    rt, bus = runtime
    bus.publish(wire.link_key(RUN, "obs", 0, 1), _pack(_good()))
    bus.publish(wire.link_key(RUN, "act", 1, 1), _pack(_good(k="act", src=1, x=[0.25])))
    assert rt.counters["obs_0"].accepted == 1 and rt.counters["act_1"].accepted == 1
    rt.tick(200)
    assert rt.state.sample_t_ns[0] == 9_000_000_000
    assert np.allclose(rt.state.u_applied, [0.25])


def test_a_message_on_the_wrong_link_is_refused(runtime):
    rt, bus = runtime
    # agent 0's state arriving on the 4 -> 1 link: sender does not match the key
    bus.publish(wire.link_key(RUN, "obs", 4, 1), _pack(_good()))
    assert rt.counters["obs_4"].rejected["bad_sender"] == 1
    # the act link only carries the agent's own commands
    bus.publish(wire.link_key(RUN, "act", 1, 1), _pack(_good(k="act", src=2, x=[0.1])))
    assert rt.counters["act_1"].rejected["bad_sender"] == 1
    # and its dimension is p = 1
    bus.publish(wire.link_key(RUN, "act", 1, 1), _pack(_good(k="act", src=1, x=[0.1, 0.2])))
    assert rt.counters["act_1"].rejected["bad_dimension"] == 1


def test_random_garbage_never_raises(runtime):
    rt, bus = runtime
    rng = np.random.default_rng(7)
    key = wire.link_key(RUN, "obs", 0, 1)
    for _ in range(500):
        bus.publish(key, rng.bytes(int(rng.integers(0, 200))))
    c = rt.counters["obs_0"]
    assert c.accepted == 0 and c.total_rejected == 500
    rt.tick(200)
    assert rt.state.sample_t_ns == [-1, -1]


def test_a_programming_error_is_not_counted_as_bad_input(runtime, caplog):
    """A bug on the receive path (here: the clock raises) is a handler error, logged
    once with its traceback; it is not a wire rejection and never escapes the callback."""
    rt, bus = runtime

    def broken():
        raise ZeroDivisionError("bug")

    rt.clock = ScenarioClock(EPOCH, 1.0, broken)
    with caplog.at_level("ERROR", logger="agentd.runtime"):
        for _ in range(3):
            bus.publish(wire.link_key(RUN, "obs", 0, 1), _pack(_good()))
    c = rt.counters["obs_0"]
    assert c.total_rejected == 0 and c.accepted == 0
    assert rt.handler_errors == 3
    errors = [r for r in caplog.records if "handler_errors" in r.message]
    assert len(errors) == 1 and errors[0].exc_info[0] is ZeroDivisionError
