"""Staleness (max_age, flags, counts), agent kills in the offline simulation (the gap,
the checkpoint rule, re-convergence) and ``agentd simulate --faults-executed``."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from agentd.cli import cli
from agentd.model import build_agent
from agentd.recovery import agent_kills, checkpoint_every, max_ages, read_executed, tick_at
from agentd.simulate import SimConfig, simulate
from agentd_testlib import PAPER_A, env, paper_gains_a, paper_gains_record
from scenario import load_scenario
from mascore.errors import ConfigError
from scenario.faults import Fault
from scenario.profiles import parse_profile

CFG = SimConfig(duration=200.0, tick_hz=20.0, publish_hz=10.0)      # dt 0.05 s


@pytest.fixture(scope="module")
def scn():
    return load_scenario(PAPER_A)


@pytest.fixture(scope="module")
def base(scn):
    return simulate(scn, paper_gains_a(), CFG)


def kill(target: str, at: float, down: float, index: int = 0) -> Fault:
    return Fault("kill", at, at + down, target=target, down=down, index=index)


# ---------------------------------------------------------------- staleness


def test_max_age_is_the_links_largest_delay_plus_one_second_or_the_scenarios(scn):
    # agent 2's in-links: obs/1/2 (6 + 2 sin), obs/3/2 (6 + 3 sin)
    assert max_ages(scn, 2) == pytest.approx((9.0, 10.0))
    rt = dataclasses.replace(scn.runtime, max_age=2.5)
    assert max_ages(scn.replace(runtime=rt), 2) == (2.5, 2.5)
    prof = parse_profile({"kind": "constant", "value": 15.0})
    f = Fault("profile", 50.0, math.inf, links=("obs/3/2",), profile=prof)
    assert max_ages(scn.replace(faults=(f,)), 2) == pytest.approx((9.0, 16.0))


def test_a_sample_older_than_max_age_is_flagged_counted_and_still_predicted(scn):
    dt = 0.05
    rt = dataclasses.replace(scn.runtime, max_age=0.5)
    m = build_agent(scn.replace(runtime=rt), 2, paper_gains_a(), dt, publish_every=1)
    st = m.initial_state()
    flags, xi_w = [], []
    for k in range(30):
        t = k * dt
        box = [env("obs", 1, t, [1.0, 0.5])] if k in (0, 20) else []
        st, out = m.step(t, st, box)
        tel = out[-1].aux
        flags.append((tel["stale_1"][0], tel["stale_3"][0]))
        xi_w.append(st.W[0].copy())
    f1 = [a for a, _ in flags]
    # link 1: sample at 0 -> stale from age > 0.5 (tick 11) until the fresh one at tick 20
    assert f1 == [0.0] * 11 + [1.0] * 9 + [0.0] * 10
    # link 3 never had a sample: stale once t > max_age
    assert [b for _, b in flags] == [0.0] * 11 + [1.0] * 19
    assert st.stale_ticks == [9, 19]
    # the stale sample is still predicted with e^{A0 age}: the held prediction moves
    assert not np.allclose(xi_w[12], xi_w[18])
    assert m.max_age == (0.5, 0.5)


# ---------------------------------------------------------------- kills in the simulation


def test_a_follower_kill_leaves_a_gap_restores_the_checkpoint_and_reconverges(scn, base):
    res = simulate(scn.replace(faults=(kill("agent3", 120.0, 5.0),)), paper_gains_a(), CFG)
    tr, tb = res.agents[3], base.agents[3]
    # before the kill, bit for bit the undisturbed run
    pre = tb.t < 120.0
    assert np.array_equal(tr.t[:pre.sum()], tb.t[pre])
    assert np.array_equal(tr["x"][:pre.sum()], tb["x"][pre])
    # the gap: no telemetry of agent 3 in [120, 125)
    assert not np.any((tr.t >= 120.0 - 1e-9) & (tr.t < 125.0 - 1e-9))
    assert tr.t[pre.sum()] == pytest.approx(125.0)
    assert len(tr.t) == len(tb.t) - 50
    (rec,) = res.stats["kills"]
    assert rec["checkpoint_t"] == 119.0 and rec["rejoined_at"] == 125.0
    assert rec["lost"] > 0 and rec["caught_up_ticks"] == 125 * 20 - 119 * 20
    assert res.summary["counters"]["kills"][0]["lost"] == rec["lost"]
    # agent 3's neighbours see its samples go stale
    assert res.stats["model"]["2"]["stale_ticks"]["obs_3"] > 0
    assert base.stats["model"]["2"]["stale_ticks"]["obs_3"] == 0
    # the kill shows in the trajectory, and the error is back to the undisturbed one by the end
    dev = np.abs(tr["x"][pre.sum():] - tb["x"][tb.t >= 125.0 - 1e-9]).max(axis=1)
    assert dev[0] > 1e-3, dev[0]
    for i in scn.ids:
        e, eb = res.tracking_norm(i), base.tracking_norm(i)
        t, t0 = res.agents[i].t, base.agents[i].t
        late, late0 = e[t >= 180.0].max(), eb[t0 >= 180.0].max()
        assert late <= 1.05 * late0 + 1e-3, (i, late, late0)


def test_the_checkpoint_is_the_last_one_before_the_kill(scn):
    rt = dataclasses.replace(scn.runtime, checkpoint_period=10.0)
    s = scn.replace(runtime=rt, faults=(kill("agent2", 130.0, 1.0),))
    res = simulate(s, paper_gains_a(), SimConfig(duration=135.0, tick_hz=20.0, publish_hz=10.0))
    assert res.stats["kills"][0]["checkpoint_t"] == 120.0
    # a kill exactly on a checkpoint tick: that tick is not run, so not its checkpoint
    s = scn.replace(runtime=rt, faults=(kill("agent2", 130.0, 1.0),
                                        kill("agent4", 120.0, 1.0, index=1)))
    res = simulate(s, paper_gains_a(), SimConfig(duration=135.0, tick_hz=20.0, publish_hz=10.0))
    by = {r["agent"]: r for r in res.stats["kills"]}
    assert by[4]["checkpoint_t"] == 110.0 and by[2]["checkpoint_t"] == 120.0


def test_the_leader_restored_and_caught_up_is_the_undisturbed_leader(scn, base):
    res = simulate(scn.replace(faults=(kill("agent0", 60.0, 3.0),)), paper_gains_a(), CFG)
    tr, tb = res.agents[0], base.agents[0]
    keep = (tb.t < 60.0 - 1e-9) | (tb.t >= 63.0 - 1e-9)
    assert np.array_equal(tr.t, tb.t[keep])
    assert np.array_equal(tr["x"], tb["x"][keep])       # autonomous: catch-up is exact
    # agent 1's sample of the leader went stale, yet its prediction e^{A0 age} stayed exact:
    # the followers do not see the leader's outage (up to rounding)
    assert res.agents[1]["stale_0"].max() == 1.0 and base.agents[1]["stale_0"].max() == 0.0
    assert res.stats["model"]["1"]["stale_ticks"]["obs_0"] > 0
    for i in scn.ids:
        d = np.abs(res.agents[i]["xi"] - base.agents[i]["xi"]).max()
        assert d < 1e-12, (i, d)


def test_kill_windows_on_the_grid():
    dt_ns = 50_000_000
    ws = agent_kills((kill("agent3", 10.01, 2.0), kill("agent3", 11.0, 5.0, 1),
                      kill("netem", 5.0, 1.0, 2), kill("agent1", 3.0, math.inf, 3)), dt_ns)
    assert set(ws) == {1, 3}
    a, b = ws[3]
    assert (a.k_kill, a.k_back, a.skipped) == (201, 241, False)
    assert b.skipped and not b.away(220)                  # killed while away: nothing
    assert ws[1][0].k_back is None and ws[1][0].away(10 ** 9)
    assert tick_at(12.3, 100_000_000) == 123 and checkpoint_every(1.0, 0.005) == 200
    assert checkpoint_every(0.001, 0.05) == 1


# ---------------------------------------------------------------- executed faults


def test_executed_kills_replace_the_scheduled_times(scn, tmp_path):
    faults = (kill("agent3", 50.0, 2.0), kill("netem", 70.0, 1.0, 1),
              Fault("outage", 80.0, 90.0, links=("obs/2/3",), p=1.0, index=2))
    f = tmp_path / "f.json"
    f.write_text(json.dumps([
        {"index": 0, "kind": "kill", "target": "agent3", "at": 55.0, "back": 58.5},
        {"index": 1, "kind": "kill", "target": "netem", "at": 71.0, "back": None,
         "hosts": ["netem", "router"]}]))
    new = read_executed(f, faults)
    assert (new[0].start, new[0].down, new[0].stop) == (55.0, 3.5, 58.5)
    assert new[1].start == 71.0 and new[1].down == math.inf
    assert new[1].roles == ("netem", "router") and new[0].roles == ("agent3",)
    assert new[2] == faults[2]


@pytest.mark.parametrize("doc, msg", [
    ({"index": 0}, "f.json: must be a list"),
    ([{"index": 0, "kind": "kill", "target": "agent3", "at": 5.0}], "f.json[0].back: required"),
    ([{"index": 0, "kind": "kill", "target": "agent3", "at": 5.0, "back": 4.0}],
     "f.json[0].back: must be > at (5)"),
    ([{"index": -1, "kind": "kill", "target": "agent3", "at": 1.0, "back": 2.0}],
     "f.json[0].index"),
    ([{"index": 9, "kind": "kill", "target": "agent3", "at": 1.0, "back": 2.0}],
     "f.json[0].index: no fault 9"),
    ([{"index": 0, "kind": "kill", "target": "agent2", "at": 1.0, "back": 2.0}],
     "f.json[0].target: fault 0 is a kill of agent3"),
    ([{"index": 0, "kind": "kill", "target": "agent3", "at": 1.0, "back": 2.0,
       "hosts": ["router"]}], "f.json[0].hosts: only for a kill of netem or the router"),
    ("{", "f.json"),
])
def test_bad_executed_faults_name_the_entry(doc, msg, tmp_path):
    f = tmp_path / "f.json"
    f.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(ConfigError) as e:
        read_executed(f, (kill("agent3", 50.0, 2.0),))
    text = str(e.value).replace(str(tmp_path) + "/", "")
    assert msg in text and "\n" not in text, text


@pytest.fixture()
def files(scn, tmp_path):
    from design.gains import save_gains

    text = PAPER_A.read_text().replace("duration = 400.0", "duration = 80.0")
    text += ('\n[[faults]]\nkind = "kill"\ntarget = "agent3"\nat = 50.0\ndown = 2.0\n')
    sfile = tmp_path / "kill.toml"
    sfile.write_text(text)
    gfile = tmp_path / "gains.json"
    save_gains(paper_gains_record(scn), gfile)
    return sfile, gfile


def _simulate(files, tmp_path, *extra):
    sfile, gfile = files
    return cli(["simulate", str(sfile), "--gains", str(gfile), "--tick-hz", "20", "--publish-hz",
                "10", "--no-rrd", "--no-plots", "--out", str(tmp_path / "o"), *extra])


def test_cli_faults_executed_overrides_the_kill(files, tmp_path, capsys):
    assert _simulate(files, tmp_path) == 0
    summary = json.loads((tmp_path / "o" / "paper-a.summary.json").read_text())
    assert summary["counters"]["kills"][0]["rejoined_at"] == 52.0
    assert "kill agent3 @50.000 (fault 0): away until 52.000" in capsys.readouterr().out
    ex = tmp_path / "executed.json"
    ex.write_text(json.dumps([{"index": 0, "kind": "kill", "target": "agent3", "at": 55.0,
                               "back": 58.5}]))
    assert _simulate(files, tmp_path, "--faults-executed", str(ex)) == 0
    (k,) = json.loads((tmp_path / "o" / "paper-a.summary.json").read_text())["counters"]["kills"]
    assert (k["at"], k["back"], k["checkpoint_t"], k["rejoined_at"]) == (55.0, 58.5, 54.0, 58.5)


@pytest.mark.parametrize("content, msg", [
    ("[{", "not valid JSON"),
    ('[{"index": 0, "kind": "kill", "target": "agent3", "at": "soon", "back": 3}]',
     "[0].at: must be a finite number"),
    (None, "cannot read executed faults"),
])
def test_cli_bad_faults_executed_exits_2_with_one_line(files, tmp_path, capsys, content, msg):
    ex = tmp_path / "bad.json"
    if content is not None:
        ex.write_text(content)
    assert _simulate(files, tmp_path, "--faults-executed", str(ex)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and str(ex) in err[0], err
