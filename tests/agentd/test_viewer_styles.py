"""The Rerun view's legends and colours: every plotted series named after its agent, one
colour per agent in every panel, written to a real recording."""

from __future__ import annotations

from agentd.viewer import FOLLOWER_RGB, LEADER_RGB, agent_color, series_styles
from agentd_testlib import PAPER_A
from scenario import load_scenario
from mascore import rerun_api


def test_every_series_is_named_and_an_agent_has_one_colour():
    scn = load_scenario(PAPER_A)
    styles = series_styles(scn)
    paths = [p for p, _, _ in styles]
    assert len(paths) == len(set(paths))
    by_path = {p: (n, c) for p, n, c in styles}
    assert by_path["agent/0/output/0"] == ("leader", LEADER_RGB)
    for i in scn.ids:
        c = agent_color(i)
        for path in (f"agent/{i}/output/0", f"agent/{i}/output/1", f"monitor/tracking_norm/{i}",
                     f"monitor/observer_error/{i}", f"agent/{i}/tick_lateness_ms"):
            assert by_path[path] == (f"follower {i}", c), path
    assert len({agent_color(i) for i in (0, *scn.ids)}) == 1 + len(scn.ids)
    assert agent_color(11) == FOLLOWER_RGB[0]          # cycled beyond ten followers
    assert not any("/" in n for n, _ in by_path.values())   # no entity paths as legends


def test_styles_go_into_a_recording(tmp_path):
    rrd = tmp_path / "styles.rrd"
    rec = rerun_api.recording("styles-test", save=str(rrd))
    for path, name, rgb in series_styles(load_scenario(PAPER_A)):
        rerun_api.style_series(rec, path, name, rgb)
    rec.flush()
    rec.disconnect()
    data = rrd.read_bytes()
    assert b"follower 3" in data and b"SeriesLines" in data
