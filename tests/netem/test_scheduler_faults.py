"""The scheduler's faults on an injected clock: cuts, partitions, bursts, profile changes,
kills of netem and of the router, in both delay semantics (scenario.faults' rule)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mascore.errors import ConfigError
from scenario.faults import check_faults, dropped, link_cuts, parse_faults, with_executed
from scenario.links import parse_link
from scenario.profiles import Constant, Piecewise, Sinusoid, with_changes
from netem.scheduler import Scheduler

NS = 1_000_000_000
P = 10_000_000                       # publish period, 100 Hz
ONE = {"kind": "constant", "value": 1.0}


def link(profile=ONE, src=2, dst=4, **kw):
    tab = {"kind": "obs", "src": src, "dst": dst, "profile": profile, "seed": 7,
           "queue_limit": 1_000_000}
    tab.update(kw)
    return parse_link(tab)


def faults(*tables, links=("obs/2/4",), agents=(0, 1, 2, 3, 4)):
    return check_faults(parse_faults(list(tables)), links, agents)


def drive(sched, names, duration_s, step_ns=P, period_ns=P):
    """The simulation's loop: at each tick, ``due`` first, then every link's sample sent now.

    Returns {link: [(release_ns, send_ns)]} of what was delivered.
    """
    got = {n: [] for n in names}
    end = int(duration_s * NS)
    now = 0
    while now <= end:
        for r in sched.due(now):
            got[r.link].append((r.release_ns, r.payload))
        if now % period_ns == 0:
            for n in names:
                sched.offer(n, now, now, now)
        now += step_ns
    return {n: np.array(v, dtype=np.int64).reshape(-1, 2) for n, v in got.items()}


def sent_times(duration_s, period_ns=P):
    return np.arange(0, int(duration_s * NS) + 1, period_ns, dtype=np.int64)


# ----------------------------------------------------------------------------- full cuts


def test_outage_drops_by_send_time_and_by_release_time_network():
    """Delay 1 s, outage [10, 12): a message is lost if sent in [10, 12) or due in [10, 12),
    i.e. sent in [9, 12); everything else is delivered at its own time."""
    fs = faults({"kind": "outage", "links": ["obs/2/4"], "start": 10.0, "stop": 12.0})
    s = Scheduler([link()], faults=fs)
    got = drive(s, ["obs/2/4"], 20.0)["obs/2/4"]
    sent = sent_times(20.0)
    sent = sent[sent + NS <= 20 * NS]                         # those due within the run
    cuts = link_cuts(fs, "obs/2/4")
    want = [t for t in sent if not dropped(cuts, t * 1e-9, (t + NS) * 1e-9, 0.5)]
    assert list(got[:, 1]) == want
    np.testing.assert_array_equal(got[:, 0] - got[:, 1], NS)
    assert not np.any((got[:, 1] >= 9 * NS) & (got[:, 1] < 12 * NS))
    st = s.stats()["obs/2/4"]
    assert st["fault_dropped"] == 300                         # 200 at send, 100 at release
    assert st["dropped_loss"] == st["burst_lost"] == st["lost_in_restart"] == 0
    assert st["in"] == st["out"] + st["fault_dropped"] + st["held"]


def test_outage_without_it_nothing_is_dropped():
    """The control of the test above: the same run without the fault loses nothing."""
    s = Scheduler([link()])
    got = drive(s, ["obs/2/4"], 20.0)["obs/2/4"]
    assert len(got) == 1901 and s.stats()["obs/2/4"]["fault_dropped"] == 0


def test_outage_paper_link_refills_once_t_minus_tau_passes_the_end():
    """tau = 1 + 0.5 sin t on the grid, outage [10, 12): no release inside it, no sample
    sent inside it delivered, none in flight at its start delivered after it, and after
    it the first sample comes at the first grid instant with g - tau(g) >= 12."""
    prof = {"kind": "sin", "offset": 1.0, "amp": 0.5, "omega": 1.0}
    fs = faults({"kind": "outage", "links": ["obs/2/4"], "start": 10.0, "stop": 12.0})
    s = Scheduler([link(prof, semantics="paper")], grid_ns=P, faults=fs)
    got = drive(s, ["obs/2/4"], 20.0, step_ns=P // 2)["obs/2/4"]
    rel, sent = got[:, 0], got[:, 1]
    assert not np.any((rel >= 10 * NS) & (rel < 12 * NS))
    assert not np.any((sent >= 10 * NS) & (sent < 12 * NS))
    after = rel >= 12 * NS
    assert np.all(sent[after] >= 12 * NS)
    grid = np.arange(12 * NS, 20 * NS, P)
    lag = grid - np.floor((1.0 + 0.5 * np.sin(grid * 1e-9)) * NS)
    first = grid[np.argmax(lag >= 12 * NS)]
    assert rel[after][0] == first
    # before the outage and after the refill the link is the same as without a fault
    ref = drive(Scheduler([link(prof, semantics="paper")], grid_ns=P), ["obs/2/4"], 20.0,
                step_ns=P // 2)["obs/2/4"]
    keep = lambda a: a[(a[:, 0] < 10 * NS) | (a[:, 0] >= first)]  # noqa: E731
    np.testing.assert_array_equal(keep(got), keep(ref))
    assert s.stats()["obs/2/4"]["fault_dropped"] > 200


def test_partition_cuts_exactly_its_links():
    names = ("obs/0/1", "obs/1/2", "obs/2/1", "obs/2/3", "obs/3/2", "obs/1/3", "act/3/3")
    fs = faults({"kind": "partition", "agents": [3], "start": 5.0, "stop": 6.0},
                links=names, agents=(0, 1, 2, 3))
    assert fs[0].links == ("obs/2/3", "obs/3/2", "obs/1/3")
    s = Scheduler([link(ONE, int(n.split("/")[1]), int(n.split("/")[2]), kind=n[:3])
                   for n in names], faults=fs)
    got = drive(s, list(names), 10.0)
    for n in names:
        d = s.stats()[n]["fault_dropped"]
        if n in fs[0].links:
            assert d == 200 and not np.any((got[n][:, 1] >= 4 * NS) & (got[n][:, 1] < 6 * NS))
        else:
            assert d == 0 and len(got[n]) == 901


# ----------------------------------------------------------------------------- loss bursts


def loss_pattern(s, n, name="obs/2/4"):
    """Which of n messages (sent 10 ms apart) were scheduled (True) or dropped."""
    return np.array([bool(s.offer(name, k, k * P, k * P)) for k in range(n)])


def test_loss_burst_rate_seeded_and_does_not_shift_the_ordinary_loss_stream():
    bern = {"model": "bernoulli", "p": 0.2}
    fs = faults({"kind": "loss", "links": ["obs/2/4"], "start": 100.0, "stop": 300.0, "p": 0.5})
    n = 40_000                                                  # 400 s at 100 Hz
    base = loss_pattern(Scheduler([link(loss=bern)]), n)
    s = Scheduler([link(loss=bern)], faults=fs)
    with_burst = loss_pattern(s, n)
    t = np.arange(n) * P
    inb = (t >= 100 * NS) & (t < 300 * NS)
    # outside the burst the very same messages are lost as without it
    np.testing.assert_array_equal(with_burst[~inb], base[~inb])
    # inside, a message is kept only if both the burst and the ordinary draw keep it
    assert not np.any(with_burst[inb] & ~base[inb])
    st = s.stats()["obs/2/4"]
    assert st["burst_lost"] + st["dropped_loss"] + st["held"] == n
    rate = st["burst_lost"] / inb.sum()
    assert abs(rate - 0.5) < 4 * math.sqrt(0.25 / inb.sum())    # ~p (4 sigma)
    assert st["dropped_loss"] == (~with_burst).sum() - st["burst_lost"]
    # deterministic by seed; another seed draws another burst
    again = loss_pattern(Scheduler([link(loss=bern)], faults=fs), n)
    np.testing.assert_array_equal(again, with_burst)
    other = loss_pattern(Scheduler([link(loss=bern, seed=8)], faults=fs), n)
    assert not np.array_equal(other[inb], with_burst[inb])


def test_loss_burst_on_a_paper_link_is_not_kept():
    fs = faults({"kind": "loss", "links": ["obs/2/4"], "start": 2.0, "stop": 4.0, "p": 0.5})
    s = Scheduler([link({"kind": "constant", "value": 0.2}, semantics="paper")],
                  grid_ns=P, faults=fs)
    got = drive(s, ["obs/2/4"], 6.0, step_ns=P // 2)["obs/2/4"]
    st = s.stats()["obs/2/4"]
    assert 60 < st["burst_lost"] < 140 and st["fault_dropped"] == 0
    inb = (got[:, 1] >= 2 * NS) & (got[:, 1] < 4 * NS)
    assert inb.sum() == 200 - st["burst_lost"]


def test_loss_burst_p1_is_a_full_cut():
    fs = faults({"kind": "loss", "links": ["obs/2/4"], "start": 10.0, "stop": 12.0, "p": 1.0})
    s = Scheduler([link()], faults=fs)
    drive(s, ["obs/2/4"], 20.0)
    st = s.stats()["obs/2/4"]
    assert st["fault_dropped"] == 300 and st["burst_lost"] == 0


# ----------------------------------------------------------------------------- profile change


def test_profile_change_switches_tau_at_at_network():
    fs = faults({"kind": "profile", "links": ["obs/2/4"], "at": 10.0,
                 "profile": {"kind": "constant", "value": 3.0}})
    s = Scheduler([link()], faults=fs)
    got = drive(s, ["obs/2/4"], 30.0)["obs/2/4"]
    d = got[:, 0] - got[:, 1]
    assert np.all(d[got[:, 1] < 10 * NS] == NS)
    assert np.all(d[got[:, 1] >= 10 * NS] == 3 * NS)
    assert s.links["obs/2/4"].profile == Constant(1.0)       # the link's table is unchanged


def test_profile_change_switches_tau_at_at_paper_by_release_time():
    """On a paper link tau is evaluated at the grid instant: from `at` on the delivered
    sample is 3 s old, before it 1 s: at `at`, t - tau(t) jumps back from 9 s to 7 s."""
    fs = faults({"kind": "profile", "links": ["obs/2/4"], "at": 10.0,
                 "profile": {"kind": "constant", "value": 3.0}})
    s = Scheduler([link(semantics="paper")], grid_ns=P, faults=fs)
    got = drive(s, ["obs/2/4"], 20.0)["obs/2/4"]
    age = got[:, 0] - got[:, 1]
    assert np.all(age[got[:, 0] < 10 * NS] == NS)
    assert np.all(age[got[:, 0] >= 10 * NS] == 3 * NS)
    assert tuple(got[got[:, 0] >= 10 * NS][0]) == (10 * NS, 7 * NS)
    assert s.stats()["obs/2/4"]["backwards"] == 1


def test_set_profile_with_now_supersedes_earlier_changes_only():
    fs = faults({"kind": "profile", "links": ["obs/2/4"], "at": 10.0,
                 "profile": {"kind": "constant", "value": 3.0}},
                {"kind": "profile", "links": ["obs/2/4"], "at": 20.0,
                 "profile": {"kind": "constant", "value": 5.0}})
    s = Scheduler([link()], faults=fs)
    s.set_profile("obs/2/4", Constant(2.0), now_ns=15 * NS)
    (r,) = s.offer("obs/2/4", 0, 16 * NS, 16 * NS)
    assert r.release_ns == 18 * NS
    (r,) = s.offer("obs/2/4", 0, 21 * NS, 21 * NS)
    assert r.release_ns == 26 * NS


def test_piecewise_profile():
    p = with_changes(Sinusoid(1.0, 0.5, 1.0), [(20.0, Constant(4.0)), (10.0, Constant(2.0))])
    assert isinstance(p, Piecewise) and p.starts == (10.0, 20.0)
    f = p.compile()
    t = np.array([0.0, 5.0, 9.999, 10.0, 15.0, 20.0, 25.0])
    want = [1.0, 1 + 0.5 * math.sin(5), 1 + 0.5 * math.sin(9.999), 2.0, 2.0, 4.0, 4.0]
    np.testing.assert_allclose([p.tau(x) for x in t], want)
    np.testing.assert_allclose([f(x) for x in t], want)
    np.testing.assert_allclose(p.tau_array(t), want)
    assert p.bounds(30.0) == (0.5, 4.0) and p.bounds(15.0) == (0.5, 2.0)
    assert with_changes(Constant(1.0), []) == Constant(1.0)
    assert "from 10" in p.describe()


# ----------------------------------------------------------------------------- process kills


KILL_NETEM = {"kind": "kill", "target": "netem", "at": 10.0, "down": 1.0}


def test_netem_kill_loses_and_counts_what_it_holds_then_starts_empty():
    """Delay 2 s: at 10 s the messages sent in [8, 10) are held (due at 10 s or later)
    and lost; offers in [10, 11) are dropped; from 11 s on everything is delivered."""
    fs = faults(KILL_NETEM)
    s = Scheduler([link({"kind": "constant", "value": 2.0})], faults=fs)
    got = drive(s, ["obs/2/4"], 20.0)["obs/2/4"]
    sent = got[:, 1]
    assert list(sent[sent < 10 * NS]) == list(range(0, 8 * NS, P))   # released before 10
    assert sent[sent >= 8 * NS][0] == 11 * NS
    st = s.stats()["obs/2/4"]
    assert st["lost_in_restart"] == 200                       # sent in [8, 10): held at 10
    assert st["down_dropped"] == 100                          # offered in [10, 11)
    assert st["fault_dropped"] == 0
    assert st["in"] == st["out"] + st["lost_in_restart"] + st["down_dropped"] + st["held"]


def test_netem_kill_due_across_it_returns_what_left_before():
    """One ``due`` call past the kill: the releases before it come out, the rest is lost."""
    s = Scheduler([link({"kind": "constant", "value": 2.0})], faults=faults(KILL_NETEM))
    for k in range(10):                                      # sent at 7.0 .. 7.9 s
        s.offer("obs/2/4", k, 7 * NS + k * NS // 10, 7 * NS + k * NS // 10)
    assert s.next_release_ns() == 9 * NS
    got = s.due(10 * NS + 1)
    assert [r.payload for r in got] == list(range(10))
    s2 = Scheduler([link({"kind": "constant", "value": 2.0})], faults=faults(KILL_NETEM))
    for k in range(10):                                      # sent at 7.5 .. 8.4 s
        s2.offer("obs/2/4", k, 7 * NS + (5 + k) * NS // 10, 7 * NS + (5 + k) * NS // 10)
    assert [r.payload for r in s2.due(30 * NS)] == list(range(5))
    assert s2.stats()["obs/2/4"]["lost_in_restart"] == 5 and len(s2) == 0


def test_netem_kill_restarts_the_random_streams():
    bern = {"model": "bernoulli", "p": 0.3}
    fs = faults(KILL_NETEM)
    s = Scheduler([link(loss=bern)], faults=fs)
    n = 2000
    before = loss_pattern(s, n)
    fresh = loss_pattern(Scheduler([link(loss=bern)]), n)
    # messages 1100.. are sent after the restart at 11 s: the stream starts over there
    np.testing.assert_array_equal(before[:1000], fresh[:1000])
    np.testing.assert_array_equal(before[1100:], fresh[:n - 1100])


def test_netem_kill_paper_link_loses_its_samples_and_refills():
    fs = faults(KILL_NETEM)
    s = Scheduler([link({"kind": "constant", "value": 0.5}, semantics="paper")],
                  grid_ns=P, faults=fs)
    got = drive(s, ["obs/2/4"], 15.0, step_ns=P // 2)["obs/2/4"]
    rel, sent = got[:, 0], got[:, 1]
    assert not np.any((rel >= 10 * NS) & (rel < 11.5 * NS))
    assert rel[rel >= 10 * NS][0] == 11.5 * NS and sent[rel >= 10 * NS][0] == 11 * NS
    st = s.stats()["obs/2/4"]
    assert st["lost_in_restart"] >= 50 and st["down_dropped"] == 100


def test_router_kill_cuts_every_link_but_netem_keeps_what_it_holds():
    """Delay 2 s, router away [10, 11): sent in [10, 11) or due in [10, 11) (sent in
    [8, 9)) dropped; sent in [9, 10) and held across the outage delivered, unlike a
    kill of netem, which loses them."""
    fs = faults({"kind": "kill", "target": "router", "at": 10.0, "down": 1.0},
                links=("obs/2/4", "obs/1/4"))
    prof = {"kind": "constant", "value": 2.0}
    s = Scheduler([link(prof), link(prof, src=1)], faults=fs)
    got = drive(s, ["obs/2/4", "obs/1/4"], 20.0)
    for name in ("obs/2/4", "obs/1/4"):
        sent = got[name][:, 1]
        assert not np.any((sent >= 8 * NS) & (sent < 9 * NS))
        assert not np.any((sent >= 10 * NS) & (sent < 11 * NS))
        assert np.sum((sent >= 9 * NS) & (sent < 10 * NS)) == 100
        st = s.stats()[name]
        assert st["fault_dropped"] == 200 and st["lost_in_restart"] == 0


def test_agent_kill_is_not_the_schedulers():
    fs = faults({"kind": "kill", "target": "agent2", "at": 1.0})
    s = Scheduler([link()], faults=fs)
    got = drive(s, ["obs/2/4"], 5.0)["obs/2/4"]
    assert len(got) == 401


# ----------------------------------------------------------------------------- executed times


def test_with_executed_replaces_at_and_down_of_the_kills():
    fs = faults(KILL_NETEM, {"kind": "outage", "links": ["obs/2/4"], "start": 1.0, "stop": 2.0},
                {"kind": "kill", "target": "agent3", "at": 5.0})
    out = with_executed(fs, [{"index": 0, "kind": "kill", "target": "netem", "at": 10.25,
                              "back": 13.0},
                             {"index": 2, "kind": "kill", "target": "agent3", "at": 5.5,
                              "back": None}])
    assert (out[0].start, out[0].down, out[0].stop) == (10.25, 2.75, 13.0)
    assert out[1] == fs[1]
    assert out[2].start == 5.5 and math.isinf(out[2].down) and math.isinf(out[2].stop)
    assert with_executed(fs, []) == fs
    # the measured down time is what the simulation's netem is away for
    s = Scheduler([link()], faults=out[:1])
    drive(s, ["obs/2/4"], 15.0)
    assert s.stats()["obs/2/4"]["down_dropped"] == 275


@pytest.mark.parametrize("rec, msg", [
    ({"index": 5, "kind": "kill", "target": "netem", "at": 1.0, "back": 2.0},
     "executed[0].index: no fault 5 in the scenario (3 faults)"),
    ({"index": 0, "kind": "kill", "target": "router", "at": 1.0, "back": 2.0},
     "executed[0].target: fault 0 is a kill of netem, got 'router'"),
    ({"index": 1, "kind": "outage", "target": "", "at": 1.0, "back": 2.0},
     "executed[0].kind: only kill faults are executed by the supervisor (fault 1 is a outage)"),
    ({"index": 0, "kind": "loss", "target": "netem", "at": 1.0, "back": 2.0},
     "executed[0].kind: fault 0 is a kill, got 'loss'"),
    ({"index": 0, "kind": "kill", "target": "netem", "at": 3.0, "back": 2.0},
     "executed[0].back: must be > at (3) or null, got 2"),
    ({"index": 0, "kind": "kill", "target": "netem", "at": -1.0, "back": 2.0},
     "executed[0].at: must be >= 0, got -1.0"),
    ({"index": 0, "kind": "kill", "target": "netem", "at": 1.0},
     "executed[0].back: required"),
    ({"index": 0, "kind": "kill", "target": "netem", "at": 1.0, "back": 2.0, "x": 1},
     "executed[0].x: unknown key (allowed: index, kind, target, at, back, hosts, router_back, cause, restored)"),
    ("kill", "executed[0]: must be a table, got 'kill'"),
])
def test_with_executed_errors_are_one_line(rec, msg):
    fs = faults(KILL_NETEM, {"kind": "outage", "links": ["obs/2/4"], "start": 1.0, "stop": 2.0},
                {"kind": "kill", "target": "agent3", "at": 5.0})
    with pytest.raises(ConfigError) as e:
        with_executed(fs, [rec])
    assert str(e.value) == msg


def test_with_executed_refuses_a_fault_twice_and_a_non_list():
    fs = faults(KILL_NETEM)
    rec = {"index": 0, "kind": "kill", "target": "netem", "at": 1.0, "back": 2.0}
    with pytest.raises(ConfigError, match=r"^executed\[1\]\.index: fault 0 is listed twice$"):
        with_executed(fs, [rec, rec])
    with pytest.raises(ConfigError, match=r"^executed: must be a list of"):
        with_executed(fs, {"index": 0})
