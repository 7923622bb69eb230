"""`agentd simulate` with network faults: the scenario's outage is a gap in the link's
deliveries, exactly where scenario.faults' rule puts it, and nowhere else."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agentd.simulate import SimConfig, simulate
from agentd_testlib import PAPER_A, paper_gains_a
from scenario import load_scenario
from scenario.faults import check_faults, dropped, link_cuts, parse_faults
from scenario.profiles import Constant

TAU = 0.0123
CFG = SimConfig(duration=4.0, tick_hz=100.0, publish_hz=50.0, record_links=True)


@pytest.fixture(scope="module")
def scn_a():
    return load_scenario(PAPER_A)


def with_faults(scn, *tables, semantics="network"):
    scn = scn.replace(links=tuple(lk.replace(profile=Constant(TAU), semantics=semantics)
                                  for lk in scn.links))
    fs = check_faults(parse_faults(list(tables)), [lk.name for lk in scn.links],
                      (0, *scn.ids))
    return scn.replace(faults=fs)


OUTAGE = {"kind": "outage", "links": ["obs/0/1"], "start": 1.0, "stop": 2.0}


def sent(lt):
    """The send times of a link's delivered messages (delivery time - achieved delay)."""
    return np.round((lt.t - lt.achieved) * 1e3) / 1e3


def test_outage_is_a_gap_in_the_links_deliveries_network(scn_a):
    scn = with_faults(scn_a, OUTAGE)
    res = simulate(scn, paper_gains_a(), CFG)
    ref = simulate(with_faults(scn_a), paper_gains_a(), CFG)
    lt, lt0 = res.links["obs/0/1"], ref.links["obs/0/1"]
    cuts = link_cuts(scn.faults, "obs/0/1")
    s0 = sent(lt0)
    keep = np.array([not dropped(cuts, s, s + TAU, 1.0) for s in s0])
    np.testing.assert_array_equal(sent(lt), s0[keep])
    assert not np.any((sent(lt) >= 1.0 - TAU) & (sent(lt) < 2.0))
    assert (~keep).sum() == 50                          # sent at 1.00 .. 1.98 s, every 20 ms
    st = res.stats["netem"]["obs/0/1"]
    assert st["fault_dropped"] == 50 and st["dropped_loss"] == 0
    # the other links deliver exactly what they deliver without the fault
    for name, other in ref.links.items():
        if name != "obs/0/1":
            np.testing.assert_array_equal(res.links[name].t, other.t)
            assert res.stats["netem"][name]["fault_dropped"] == 0
    # and the receiver sees it: follower 1's sample of the leader ages through the outage
    tr = res.agents[1]
    age = tr["age_0"][:, 0]
    during = (tr.t > 1.5) & (tr.t < 2.0)
    assert age[during].max() > 0.9 and age[tr.t > 2.1].max() < 0.05


def test_outage_is_a_gap_in_the_links_deliveries_paper(scn_a):
    """Paper links: no grid release inside the outage, and after it the first sample is
    one sent after its end (the pipeline refills once t - tau passes the end)."""
    scn = with_faults(scn_a, OUTAGE, semantics="paper")
    res = simulate(scn, paper_gains_a(), CFG)
    lt = res.links["obs/0/1"]
    rel = lt.t - (lt.achieved - lt.target)           # the grid instants (release times)
    assert not np.any((rel >= 1.0) & (rel < 2.0))
    after = rel >= 2.0
    assert sent(lt)[after].min() >= 2.0
    assert rel[after].min() < 2.0 + TAU + 0.02 + 1e-9
    assert res.stats["netem"]["obs/0/1"]["fault_dropped"] > 50


def test_netem_and_router_kills_in_the_simulation(scn_a):
    """A kill of netem: every link's held messages lost, nothing through while it is down;
    a kill of the router: every link cut for as long, nothing held lost.  Checked by
    breaking simulate to ignore record_links (no link traces): it fails."""
    kill = {"kind": "kill", "target": "netem", "at": 1.005, "down": 0.5}
    res = simulate(with_faults(scn_a, kill), paper_gains_a(), CFG)
    assert sorted(res.links) == sorted(lk.name for lk in scn_a.links)   # no loop on {}
    for name, lt in res.links.items():
        rel = lt.t - lt.achieved + lt.target           # netem's release times
        assert not np.any((rel >= 1.005) & (rel < 1.505)), name
        # the sample sent at 1.0 s was in flight at the kill; 1.02 .. 1.5 s were refused
        assert not np.any((sent(lt) >= 1.0) & (sent(lt) < 1.505)), name
        st = res.stats["netem"][name]
        assert st["down_dropped"] == 25 and st["lost_in_restart"] == 1 and st["out"] > 100
    router = {"kind": "kill", "target": "router", "at": 1.0, "down": 0.5}
    res = simulate(with_faults(scn_a, router), paper_gains_a(), CFG)
    assert sorted(res.links) == sorted(lk.name for lk in scn_a.links)
    for name, lt in res.links.items():
        assert not np.any((sent(lt) >= 1.0 - TAU) & (sent(lt) < 1.5)), name
        st = res.stats["netem"][name]
        assert st["fault_dropped"] == 25 and st["lost_in_restart"] == 0


@pytest.mark.parametrize("target", ["agent2", "netem"])
def test_an_unplanned_outage_replays_as_the_kill_it_was(scn_a, target):
    """A crash nobody planned (the supervisor's record, ``index`` null) is replayed exactly
    as a scheduled kill of the same process over the same window, and differs from a run
    without it (so the record is not ignored)."""
    from scenario.faults import with_executed

    planned = with_faults(scn_a, {"kind": "kill", "target": target, "at": 1.0, "down": 1.0})
    planned = planned.replace(faults=with_executed(planned.faults, [
        {"index": 0, "kind": "kill", "target": target, "at": 1.2, "back": 2.05}]))
    clean = with_faults(scn_a)
    unplanned = clean.replace(faults=with_executed(clean.faults, [
        {"index": None, "kind": "kill", "cause": "crash", "target": target, "at": 1.2,
         "back": 2.05}]))
    assert [f.cause for f in unplanned.faults] == ["crash"]
    a = simulate(planned, paper_gains_a(), CFG)
    b = simulate(unplanned, paper_gains_a(), CFG)
    c = simulate(clean, paper_gains_a(), CFG)
    ya, yb, yc = (np.asarray(r.summary["agents"]["2"]["final_tracking"]) for r in (a, b, c))
    assert ya == yb and ya != yc
    for name in a.links:
        np.testing.assert_array_equal(a.links[name].t, b.links[name].t)


def test_a_kill_replays_from_the_checkpoint_the_agent_restored(scn_a):
    """The executed record's ``restored``: the newest checkpoint before the kill replays as
    the rule does; an older one (a checkpoint writer that lagged) replays differently."""
    from scenario.faults import with_executed

    scn = with_faults(scn_a, {"kind": "kill", "target": "agent2", "at": 2.0, "down": 0.5})
    scn = scn.replace(runtime=dataclasses.replace(scn.runtime, checkpoint_period=0.25))

    def run(restored):
        rec = {"index": 0, "kind": "kill", "target": "agent2", "at": 2.03, "back": 2.6}
        if restored is not None:
            rec["restored"] = restored
        s = scn.replace(faults=with_executed(scn.faults, [rec]))
        r = simulate(s, paper_gains_a(), CFG)
        return r.summary["agents"]["2"]["final_tracking"], r.stats["kills"][0]["checkpoint_t"]

    rule, newest, older = run(None), run(2.0), run(1.5)
    assert rule == newest and rule[1] == 2.0
    assert older[1] == 1.5 and older[0] != rule[0]
