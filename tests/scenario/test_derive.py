"""Deriving a scenario by field path (scenario.replace) and writing one as TOML."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import scenario
from mascore.errors import ScenarioError
from scenario import toml

ROOT = Path(__file__).resolve().parents[2]
SCN = ROOT / "deploy" / "scenarios"


@pytest.fixture(scope="module")
def paper():
    return scenario.load_scenario(SCN / "paper_a.toml")


def test_a_selector_sets_every_matching_element_and_nothing_else(paper):
    s = scenario.replace(paper, "links[kind=act].profile.offset", 2.3)
    for old, new in zip(paper.links, s.links):
        if old.kind == "act":
            assert new.profile.offset == 2.3 and new.profile.amp == old.profile.amp
        else:
            assert new == old
    assert paper.link("act", 1, 1).profile.offset == 0.5          # the original is untouched
    assert paper.document["links"][6]["profile"]["offset"] == 0.5
    assert s.source is None and s.hash == paper.hash               # delays are not design content


def test_several_paths_names_indices_and_absent_tables(paper):
    s = scenario.replace(paper, {
        "design.tau_bar": 1.2,
        "runtime.supervision.watchdog": 2.5,                       # absent table: created
        "links[obs/2/4].loss": {"model": "bernoulli", "p": 0.1},
        "links[kind=obs,dst=1].profile.amp": 0.5,                  # 0 -> 1 and 4 -> 1
        "faults": [{"kind": "kill", "target": "agent2", "at": 10.0}],
        "faults[0].at": 20.0,                                      # in order: set, then edit
        "followers[-1].x0": [0.0, 0.0, 0.0],
    })
    assert s.design.tau_bar == 1.2 and s.hash != paper.hash
    assert s.runtime.supervision.watchdog == 2.5
    assert s.link("obs", 2, 4).loss.p == 0.1
    assert s.link("obs", 0, 1).profile.amp == s.link("obs", 4, 1).profile.amp == 0.5
    assert s.link("obs", 1, 2).profile.amp == paper.link("obs", 1, 2).profile.amp
    assert s.faults[0].start == 20.0
    assert list(s.follower(4).x0) == [0.0, 0.0, 0.0]


def test_none_removes_a_key_so_its_default_applies(paper):
    s = scenario.replace(paper, {"design.algorithm": 1, "design.chi": None})
    assert s.design.chi is None and "chi" not in s.document["design"]
    s = scenario.replace(paper, "runtime.phases", None)
    assert s.runtime.phases == (0.0, s.runtime.duration)


@pytest.mark.parametrize("path, value, message", [
    ("links[kind=act].profile.ofset", 1.0,
     r"^links\[kind=act\]\.profile\.ofset: links\[6\]\.profile\.ofset is not a field of the "
     r"scenario \(links\[6\]\.profile has: kind, offset, amp, omega, phase, clip\)$"),
    ("design.taubar", 1.0, r"^design\.taubar: design\.taubar is not a field .*tau_bar"),
    ("colour", "red", r"^colour: colour is not a field of the scenario \(the file has: format"),
    ("links.profile.offset", 1.0, r"^links\.profile\.offset: links is a list; select its "
                                  r"elements with links\[3\], links\[\*\] or links\[key=value\]$"),
    ("links[kind=tel].profile", {}, r"matches no element$"),
    ("links[99].src", 1, r"^links\[99\]\.src: links has 10 elements, no \[99\]$"),
    ("links[fast].src", 1, r"is not a selector"),
    ("followers[0].A[0]", [1.0], r"followers\[0\]\.A is not a list"),
    ("design..tau_bar", 1.0, r"is not a key"),
    # a known path with a bad value: the parser's own message
    ("runtime.duration", -1.0, r"^runtime\.duration: must be > 0, got -1\.0$"),
    ("links[kind=act].profile.offset", "x", r"^links\[6\]\.profile\.offset: must be a finite"),
    ("links[0].dst", 3, r"^links: graph edge 0->1 has no delay profile"),
])
def test_a_bad_path_or_value_is_refused_naming_it(paper, path, value, message):
    with pytest.raises(ScenarioError, match=message) as e:
        scenario.replace(paper, path, value)
    assert "\n" not in str(e.value)


def test_a_record_changed_without_validation_cannot_be_derived_from(paper):
    changed = paper.replace(links=paper.links[:-1])
    assert changed.document is None
    with pytest.raises(ScenarioError, match="was not parsed from a document"):
        scenario.replace(changed, "design.tau_bar", 1.0)
    s = paper.with_design(tau_bar=1.1)               # a command-line override keeps it
    assert scenario.replace(s, "seed", 3).design.tau_bar == 1.1


def test_a_derived_scenario_written_as_toml_loads_as_the_same_scenario(paper, tmp_path):
    s = scenario.replace(paper, {"links[kind=act].profile.offset": 2.3, "seed": 7,
                                 "runtime.supervision.window": 30.0})
    f = tmp_path / "derived.toml"
    f.write_text(toml.dumps(s.document, header="derived from paper_a"))
    again = scenario.load_scenario(f)
    assert again.hash == s.hash and again.links == s.links and again.runtime == s.runtime
    assert f.read_text().startswith("# derived from paper_a\n")


@pytest.mark.parametrize("name", ["paper_a", "paper_b", "paper_c", "homogeneous"])
def test_toml_dumps_is_the_inverse_of_tomllib(name):
    doc = scenario.load_scenario(SCN / f"{name}.toml").document
    assert tomllib.loads(toml.dumps(doc)) == doc


def test_toml_values():
    assert toml.value({"a b": [1, 2.5, True, "x"]}) == '{ "a b" = [1, 2.5, true, "x"] }'
    assert toml.value(float("inf")) == "inf" and toml.value(float("-inf")) == "-inf"
    with pytest.raises(TypeError, match="no TOML form"):
        toml.value(object())
