"""The [[faults]] schedule: strict parsing, one-line errors, checks against the scenario."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from design.exceptions import ScenarioError
from scenario import load_scenario
from mascore.errors import ConfigError
from scenario_cases import BAD_FAULTS
from scenario.faults import (check_faults, dropped, fault_label, link_cuts, parse_faults,
                             process_kills, profile_changes)

LINKS = ["obs/0/1", "obs/1/2", "obs/3/2", "obs/2/3", "obs/2/4", "obs/4/1",
         "act/1/1", "act/2/2", "act/3/3", "act/4/4"]
AGENTS = [0, 1, 2, 3, 4]


def test_every_kind_parses_and_a_partition_cuts_exactly_its_links():
    f = check_faults(parse_faults([
        {"kind": "kill", "target": "agent3", "at": 120.0, "down": 3.0},
        {"kind": "outage", "links": ["obs/2/3"], "start": 100.0, "stop": 130.0},
        {"kind": "partition", "agents": [3, 4], "others": [2], "start": 150.0, "stop": 180.0},
        {"kind": "partition", "agents": [4], "start": 10.0, "stop": 20.0},
        {"kind": "profile", "links": ["obs/0/1"], "at": 250.0,
         "profile": {"kind": "constant", "value": 8.0}},
        {"kind": "loss", "links": ["obs/1/2"], "start": 300.0, "stop": 310.0, "p": 0.5},
    ]), LINKS, AGENTS)
    assert [x.kind for x in f] == ["kill", "outage", "partition", "partition", "profile", "loss"]
    assert set(f[2].links) == {"obs/3/2", "obs/2/3", "obs/2/4"}
    assert set(f[3].links) == {"obs/2/4", "obs/4/1"}
    assert (f[0].start, f[0].stop) == (120.0, 123.0)
    assert math.isinf(f[4].stop) and f[4].profile.tau(0.0) == 8.0
    assert fault_label(f[1]) == "outage obs/2/3 [100, 130)"
    assert process_kills(f) == (f[0],)
    assert profile_changes(f, "obs/0/1")[0][0] == 250.0
    cuts = link_cuts(f, "obs/2/3")
    assert dropped(cuts, 105.0, 111.0, 0.9)            # sent in the outage
    assert dropped(cuts, 95.0, 101.0, 0.9)             # released in it
    assert not dropped(cuts, 131.0, 137.0, 0.9)
    burst = link_cuts(f, "obs/1/2")
    assert dropped(burst, 305.0, 311.0, 0.4) and not dropped(burst, 305.0, 311.0, 0.6)


@pytest.mark.parametrize("table, message", BAD_FAULTS)
def test_bad_faults_are_refused_in_one_line(table, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")) as e:
        check_faults(parse_faults([table]), LINKS, AGENTS)
    assert "\n" not in str(e.value)


def test_the_scenario_carries_its_checked_faults(tmp_path):
    base = Path("deploy/scenarios/paper_a.toml").read_text()
    p = tmp_path / "s.toml"
    p.write_text(base + '\n[[faults]]\nkind = "partition"\nagents = [3, 4]\nothers = [2]\n'
                        'start = 150.0\nstop = 180.0\n')
    s = load_scenario(p)
    assert s.faults[0].links == ("obs/3/2", "obs/2/3", "obs/2/4")
    p.write_text(base + '\n[[faults]]\nkind = "kill"\ntarget = "agent7"\nat = 1.0\n')
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.target"):
        load_scenario(p)
    p.write_text(base.replace("[runtime]", "[runtime.supervision]\nagents = \"sometimes\"\n\n[runtime]"))
    with pytest.raises(ScenarioError, match="runtime.supervision.agents"):
        load_scenario(p)


def test_executed_unplanned_outages():
    """The supervisor's records of outages nobody planned (index null, a cause)."""
    import math

    from scenario.faults import fault_label, with_executed

    base = ()
    out = with_executed(base, [
        {"index": None, "kind": "kill", "cause": "hang", "target": "agent3", "at": 10.0,
         "back": 12.5},
        {"index": None, "kind": "kill", "cause": "crash", "target": "netem", "at": 20.0,
         "back": None, "hosts": ["netem", "router"]}])
    assert [(f.cause, f.target, f.start, f.down, f.index) for f in out] == [
        ("hang", "agent3", 10.0, 2.5, 0), ("crash", "netem", 20.0, math.inf, 1)]
    assert out[1].roles == ("netem", "router") and fault_label(out[0]) == "hang agent3 @10"
    bad = [
        ({"index": None, "kind": "kill", "cause": "boom", "target": "agent3", "at": 1,
          "back": 2}, "executed[0].cause"),
        ({"index": None, "kind": "kill", "cause": "crash", "target": "viewer", "at": 1,
          "back": 2}, "executed[0].target"),
        ({"index": None, "kind": "kill", "cause": "crash", "target": "agent1", "at": 3,
          "back": 2}, "executed[0].back"),
        ({"index": None, "kind": "kill", "target": "agent1", "at": 3, "back": 4},
         "executed[0].cause"),
    ]
    for rec, field in bad:
        with pytest.raises(ConfigError, match=re.escape(field)):
            with_executed(base, [rec])


def test_a_hang_is_a_kill_ended_by_the_watchdog():
    from scenario.faults import fault_label, process_kills

    (f,) = parse_faults([{"kind": "hang", "target": "agent2", "at": 50.0}])
    assert (f.kind, f.cause, f.start, f.down) == ("kill", "hang", 50.0, 2.0)
    assert process_kills([f]) == (f,) and fault_label(f) == "hang agent2 @50"
    assert f.to_table() == {"kind": "hang", "target": "agent2", "at": 50.0, "down": 2.0}
    with pytest.raises(ConfigError, match=r"faults\[0\]\.target"):
        parse_faults([{"kind": "hang", "target": "viewer", "at": 5.0}])


def test_a_new_fault_kind_is_one_class(monkeypatch):
    """The registry: a kind registered in KINDS, with its keys in the schema, is parsed,
    checked, labelled, tabled and routed (netem's or the supervisor's) with no other
    change."""
    from scenario import schema as S
    from scenario.faults import KINDS, Fault, FaultKind, OutageKind, fault_label, network_faults, \
        process_kills

    class Blackout(OutageKind):
        name = "blackout"

        def label(self, f):
            return f"blackout of {len(f.links)} links"

    class Freeze(FaultKind):          # a process fault of a new kind
        name = "freeze"
        applies = "supervisor"
        signal = "STOP"

        def parse(self, t, where, index, base_dir):
            return Fault("freeze", t["at"], math.inf, target=t["target"], index=index)

        def table(self, f):
            return {"kind": "freeze", "target": f.target, "at": f.start}

        def label(self, f):
            return f"freeze {f.target}"

    monkeypatch.setitem(KINDS, "blackout", Blackout())
    monkeypatch.setitem(KINDS, "freeze", Freeze())
    monkeypatch.setitem(S.FAULT.variants, "blackout", S.FAULT.variants["outage"])
    monkeypatch.setitem(S.FAULT.variants, "freeze", S.Table(fields={
        "kind": S.Const(value="freeze"), "target": S.Str(), "at": S.Num(rule="nonneg")}))
    b, z = parse_faults([{"kind": "blackout", "links": ["obs/0/1"], "start": 1, "stop": 2},
                         {"kind": "freeze", "target": "agent1", "at": 3.0}])
    assert fault_label(b) == "blackout of 1 links" and b.to_table()["kind"] == "blackout"
    assert network_faults([b, z]) == (b,) and process_kills([b, z]) == (z,)
    assert link_cuts([b, z], "obs/0/1") == ((1.0, 2.0, 1.0),)      # netem applies it
    with pytest.raises(ConfigError, match=r"faults\[0\]\.links\[0\]: obs/9/9 is not a link"):
        check_faults(parse_faults([{"kind": "blackout", "links": ["obs/9/9"], "start": 1,
                                    "stop": 2}]), ["obs/0/1"], [0, 1])
    with pytest.raises(ConfigError, match="must be one of kill, hang, outage"):
        parse_faults([{"kind": "nope"}])
