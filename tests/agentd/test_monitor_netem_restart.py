"""The monitor counts a netem restart and what the instance before held as lost."""

from __future__ import annotations

import msgpack
import pytest

from agentd.monitor import Monitor
from agentd_testlib import PAPER_A
from scenario import load_scenario
from mascore import wire
from mascore.clock import ScenarioClock

RUN = "mon"


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


def stats(instance, held, **extra):
    d = {"shard": "0/1", "instance": instance,
         "links": {"obs/0/1": {"held": held[0]}, "obs/1/2": {"held": held[1]}}, **extra}
    return msgpack.packb(d, use_bin_type=True)


def test_instance_change_counts_a_restart_and_the_held_messages(scn):
    mon = Monitor(scn, RUN, ScenarioClock(0, 1.0))
    key = wire.stats_key(RUN, 0)
    mon.on_stats(key, stats("1-10", (3, 4)))
    mon.on_stats(key, stats("1-10", (5, 7)))          # the same netem: nothing lost yet
    assert mon.counters()["netem"]["restarts"] == 0
    mon.on_stats(key, stats("2-11", (1, 1)))          # restarted: its last stats held 12
    c = mon.counters()["netem"]
    assert c["restarts"] == 1 and c["lost_in_restart"] == 12
    assert c["shards"]["0"]["instance"] == "2-11"
    mon.on_stats(key, stats("1-10", (9, 9), final=True))   # a late map of the one before
    mon.on_stats(key, stats("2-11", (2, 0)))
    mon.on_stats(key, stats("3-12", (0, 0)))
    c = mon.counters()["netem"]
    assert c["restarts"] == 2 and c["lost_in_restart"] == 14
    # another shard is another netem
    mon.on_stats(wire.stats_key(RUN, 1), stats("4-13", (5, 5)))
    assert mon.counters()["netem"]["restarts"] == 2
    # bad held values count nothing, and never raise
    bad = msgpack.packb({"instance": "5-14", "links": {"a": {"held": "x"}, "b": 3,
                                                        "c": {"held": True}}})
    mon.on_stats(key, bad)
    mon.on_stats(key, stats("6-15", (0, 0)))
    c = mon.counters()["netem"]
    assert c["restarts"] == 4 and c["lost_in_restart"] == 14
    assert mon.result()["counters"]["netem"]["lost_in_restart"] == 14
