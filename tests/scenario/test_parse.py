"""Strict loading of scenario files: every validation rule, one line, exit 2."""

from __future__ import annotations

import copy
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from design.exceptions import ScenarioError
from scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
SCN = ROOT / "deploy" / "scenarios"


def paper() -> dict:
    return tomllib.loads((SCN / "paper_a.toml").read_text())


def refused(data: dict, field: str) -> str:
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(data, base_dir=SCN)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(field), msg
    return msg


@pytest.mark.parametrize("name", ["paper_a", "paper_b", "paper_c", "homogeneous"])
def test_shipped_scenarios_load(name):
    s = load_scenario(SCN / f"{name}.toml")
    assert s.N == 4
    assert len(s.links) == 10
    assert s.ids == (1, 2, 3, 4)


def test_paper_scenario_content():
    s = load_scenario(SCN / "paper_a.toml")
    np.testing.assert_array_equal(s.leader.A, [[0, 1], [0, -1]])
    # NOTES.md correction: A3(4,4) = A3(5,5) = -0.2003
    assert s.follower(3).A[3, 3] == -0.2003 and s.follower(3).A[4, 4] == -0.2003
    assert {(e.src, e.dst) for e in s.edges} == {(0, 1), (1, 2), (3, 2), (2, 3), (2, 4), (4, 1)}
    assert s.follower(1).plant_key == s.follower(4).plant_key != s.follower(2).plant_key
    a = s.adjacency()
    assert a[1, 0] == 1 and a[1, 4] == 1 and a[0].sum() == 0
    L = s.laplacian()
    np.testing.assert_allclose(L.sum(axis=1), 0)
    assert s.L1().shape == (4, 4) and s.L2().shape == (4, 1)
    assert dict(s.in_neighbors(2)) == {1: 1.0, 3: 1.0}
    # the paper's 2->4 delay: 6 + 4 sin(2t)
    lk = s.link("obs", 2, 4)
    assert lk.profile.tau(np.pi / 4) == pytest.approx(10.0)
    d = s.follower(1).disturbance
    np.testing.assert_allclose(d.value(200.3), 13 * np.array(
        [np.sin(10 * 200.3), np.cos(10 * 200.3), np.sin(20 * 200.3)]))
    np.testing.assert_array_equal(d.value(100.0), 0)
    assert s.runtime.duration == 400 and s.design.tau_bar == 0.9


def test_homogeneous_fills_plants():
    s = load_scenario(SCN / "homogeneous.toml")
    assert s.mode == "homogeneous"
    for f in s.followers:
        np.testing.assert_array_equal(f.A, s.leader.A)
        np.testing.assert_array_equal(f.C, np.eye(3))
    assert len({f.plant_key for f in s.followers}) == 1


def test_hash_tracks_design_content_only():
    s = load_scenario(SCN / "paper_a.toml")
    d = paper()
    d["runtime"]["duration"] = 50.0
    assert parse_scenario(d, base_dir=SCN).hash == s.hash
    d["design"]["tau_bar"] = 1.0
    assert parse_scenario(d, base_dir=SCN).hash != s.hash
    d = paper()
    d["followers"][0]["A"][2][2] = -2.5
    assert parse_scenario(d, base_dir=SCN).hash != s.hash
    assert s.with_design(tau_bar=1.2).design.tau_bar == 1.2


def test_unknown_keys_refused():
    d = paper(); d["colour"] = "red"; refused(d, "colour")
    d = paper(); d["followers"][1]["mass"] = 1; refused(d, "followers[1].mass")
    d = paper(); d["design"]["tau_max"] = 1; refused(d, "design.tau_max")
    d = paper(); d["leader"]["B"] = [[1.0]]; refused(d, "leader.B")
    d = paper(); d["graph"]["edges"][0]["delay"] = 1; refused(d, "graph.edges[0].delay")


def test_missing_keys_refused():
    d = paper(); del d["followers"][2]["B"]; refused(d, "followers[2].B")
    d = paper(); del d["leader"]; refused(d, "leader")
    d = paper(); del d["links"]; refused(d, "links")


def test_wrong_dimensions_refused():
    d = paper(); d["followers"][2]["B"] = d["followers"][2]["B"][:5]
    assert "expected 6 rows" in refused(d, "followers[2].B")
    d = paper(); d["followers"][0]["C"] = [[1.0, 0.0], [0.0, 1.0]]
    refused(d, "followers[0].C")
    d = paper(); d["followers"][0]["A"] = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    assert "square" in refused(d, "followers[0].A")
    d = paper(); d["leader"]["x0"] = [1.0]; refused(d, "leader.x0")
    d = paper(); d["followers"][3]["x0"] = [0.0, 0.0]; refused(d, "followers[3].x0")
    d = paper(); d["followers"][0]["A"][1] = [0.0, 1.0]; refused(d, "followers[0].A")
    d = paper(); d["followers"][0]["disturbance"]["terms"][0]["vector"] = [1.0]
    refused(d, "followers[0].disturbance.terms[0].vector")


def test_non_finite_refused():
    d = paper(); d["followers"][1]["A"][0][0] = float("nan")
    refused(d, "followers[1].A[0][0]")
    d = paper(); d["observer"]["epsilon"] = float("inf"); refused(d, "observer.epsilon")
    d = paper(); d["design"]["delta"] = -0.1; refused(d, "design.delta")
    d = paper(); d["followers"][1]["x0"][0] = "a"; refused(d, "followers[1].x0[0]")


def test_graph_without_spanning_tree_refused():
    d = paper()
    d["graph"]["edges"] = [e for e in d["graph"]["edges"] if not (e["src"] == 0)]
    d["links"] = [lk for lk in d["links"] if not (lk["kind"] == "obs" and lk["src"] == 0)]
    msg = refused(d, "graph.edges")
    assert "spanning tree" in msg and "1, 2, 3, 4" in msg


def test_graph_edge_rules():
    d = paper(); d["graph"]["edges"].append({"src": 9, "dst": 1}); refused(d, "graph.edges[6].src")
    d = paper(); d["graph"]["edges"].append({"src": 1, "dst": 0}); refused(d, "graph.edges[6].dst")
    d = paper(); d["graph"]["edges"].append(dict(d["graph"]["edges"][0]))
    assert "duplicate" in refused(d, "graph.edges[6]")


def test_link_without_profile_refused():
    d = paper()
    d["links"] = [lk for lk in d["links"] if not (lk["src"] == 2 and lk["dst"] == 4)]
    assert "2->4" in refused(d, "links")
    d = paper()
    d["links"] = [lk for lk in d["links"] if not (lk["kind"] == "act" and lk["src"] == 3)]
    assert "follower 3" in refused(d, "links")


def test_link_not_in_graph_refused():
    d = paper()
    d["links"].append({"kind": "obs", "src": 3, "dst": 4,
                       "profile": {"kind": "constant", "value": 1.0}})
    refused(d, "links[10]")


def test_bad_profile_refused_with_field():
    d = paper(); d["links"][4]["profile"]["omega"] = "fast"
    refused(d, "links[4].profile.omega")
    d = paper(); d["links"][0]["profile"]["kind"] = "eval"
    refused(d, "links[0].profile")


def test_negative_delay_refused_over_the_duration():
    # links[3] is 2->3; offset 2, amp 4: below 0 from t = 3.666 s, -2 s at 3 pi / 2.
    d = paper(); d["links"][3]["profile"] = {"kind": "sin", "offset": 2.0, "amp": 4.0,
                                             "omega": 1.0}
    msg = refused(d, "links[3].profile")
    assert msg == ("links[3].profile: goes negative (from t = 3.666 s, -2.000 s at "
                   "t = 4.712 s); set clip = true to clip it to 0 on purpose")
    d["runtime"]["duration"] = 3.0; d["runtime"]["phases"] = [0.0, 3.0]
    assert parse_scenario(d, base_dir=SCN).link("obs", 2, 3).profile.bounds(3.0)[0] > 0
    d = paper(); d["links"][6]["profile"] = {"kind": "sin", "offset": -6.0, "amp": 4.0,
                                             "omega": 1.0, "clip": True}
    assert parse_scenario(d, base_dir=SCN).link("act", 1, 1).profile.tau(2.0) == 0.0


def test_parameters_refused():
    d = paper(); d["design"]["algorithm"] = 3; refused(d, "design.algorithm")
    d = paper(); d["design"]["algorithm"] = 2; del d["design"]["chi"]; refused(d, "design.chi")
    d = paper(); d["runtime"]["publish_hz"] = 300.0; refused(d, "runtime.publish_hz")
    d = paper(); d["runtime"]["phases"] = [0.0, 300.0, 200.0]; refused(d, "runtime.phases")
    d = paper(); d["format"] = "other"; refused(d, "format")
    d = paper(); d["version"] = 2; refused(d, "version")
    d = paper(); d["mode"] = "mixed"; refused(d, "mode")
    d = paper(); d["followers"][1]["id"] = 1; refused(d, "followers[1].id")


def test_homogeneous_rules():
    d = tomllib.loads((SCN / "homogeneous.toml").read_text())
    e = copy.deepcopy(d); e["followers"][0]["A"] = [[0.0]]; refused(e, "followers[0].A")
    e = copy.deepcopy(d); del e["plant"]; refused(e, "plant")
    e = copy.deepcopy(d); e["plant"]["B"] = [[0.0], [2.0]]; refused(e, "plant.B")


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    p = tmp_path / "bad.toml"
    p.write_text("name = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)


def test_cli_exit_code_2_one_line(tmp_path):
    """A bad scenario on the command line: one line on stderr naming the field, exit 2."""
    text = (SCN / "paper_a.toml").read_text().replace("\nepsilon = 0.3", "\nepsilon = -0.3")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = subprocess.run([sys.executable, "-m", "design.cli", "check", str(p)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "observer.epsilon" in lines[0], r.stderr
