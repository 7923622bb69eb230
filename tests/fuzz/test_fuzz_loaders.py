"""Fuzzing the scenario and gains loaders: every input is a valid record or the
project's own error (:class:`mascore.errors.ConfigError`) with one line."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzlib import count, mutated, one_line
from mascore.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
PAPER_A = ROOT / "deploy" / "scenarios" / "paper_a.toml"
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                      HealthCheck.data_too_large,
                                                      HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def scenario():
    from scenario import load_scenario

    return load_scenario(PAPER_A)


@pytest.fixture(scope="module")
def gains_doc(scenario):
    from design.api import design_scenario
    from design.gains import gains_to_dict

    return json.loads(json.dumps(gains_to_dict(design_scenario(scenario, warn=lambda m: None))))


SCENARIO_DOC = tomllib.loads(PAPER_A.read_text())


def _expect_clean(fn, *args):
    count(fn.__name__)
    try:
        return fn(*args)
    except ConfigError as e:
        assert one_line(e), str(e)
        return None


@settings(max_examples=1500, **SETTINGS)
@given(mutated(SCENARIO_DOC, rounds=2))
def test_mutated_scenarios(doc):
    from scenario import Scenario, parse_scenario

    out = _expect_clean(parse_scenario, doc, PAPER_A.parent)
    assert out is None or isinstance(out, Scenario)


@settings(max_examples=1000, **SETTINGS)
@given(data=st.data())
def test_mutated_gains(scenario, gains_doc, data):
    from design.gains import Gains, gains_from_dict

    doc = data.draw(mutated(gains_doc, rounds=2))
    out = _expect_clean(gains_from_dict, doc, scenario)
    assert out is None or isinstance(out, Gains)


@settings(max_examples=300, **SETTINGS)
@given(st.binary(max_size=400), st.sampled_from(["scenario", "gains"]))
def test_random_bytes_files(tmp_path_factory, scenario, blob, which):
    from design.gains import load_gains
    from scenario import load_scenario

    p = tmp_path_factory.mktemp("fuzz") / ("f.toml" if which == "scenario" else "f.json")
    p.write_bytes(blob)
    if which == "scenario":
        _expect_clean(load_scenario, p)
    else:
        _expect_clean(load_gains, p, scenario)


@settings(max_examples=300, **SETTINGS)
@given(st.floats(0.0, 1.0, exclude_max=True), st.sampled_from(["scenario", "gains"]))
def test_truncated_files(tmp_path_factory, scenario, gains_doc, frac, which):
    from design.gains import load_gains
    from scenario import load_scenario

    d = tmp_path_factory.mktemp("trunc")
    if which == "scenario":
        text = PAPER_A.read_text()
        p = d / "s.toml"
        p.write_text(text[: int(frac * len(text))])
        # a truncated scenario may still parse when the cut falls on a line end of an
        # optional table; it must then be a valid scenario, never a traceback
        _expect_clean(load_scenario, p)
    else:
        text = json.dumps(gains_doc)
        p = d / "g.json"
        p.write_text(text[: int(frac * len(text))])
        _expect_clean(load_gains, p, scenario)


def _refused(fn, *args) -> str:
    with pytest.raises(ConfigError) as ei:
        fn(*args)
    assert one_line(ei.value), str(ei.value)
    return str(ei.value)


def test_huge_values(scenario, gains_doc):
    """Huge inputs: an invalid one is refused in one line naming its field, a valid one
    (a long name, a huge seed) is kept as given.  Checked by breaking parse_scenario to
    skip the size check of leader.x0: it fails."""
    from design.gains import gains_from_dict
    from scenario import parse_scenario

    def with_value(path, value):
        doc = json.loads(json.dumps(SCENARIO_DOC))
        node = doc
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value
        return doc

    msg = _refused(parse_scenario, with_value(("leader", "x0"), [0.0] * 100_000), PAPER_A.parent)
    assert msg == "leader.x0: expected 2 entries (the size of leader.A), got 100000"
    # a 300 x 300 leader.A is a matrix; the leader.C of paper_a (2 columns) no longer fits it
    msg = _refused(parse_scenario, with_value(("leader", "A"), [[1.0] * 300] * 300),
                   PAPER_A.parent)
    assert msg == "leader.C: expected 300 columns (the size of leader.A), got 2"
    # no limit on a name's length or a seed's size: both valid, both kept
    s = parse_scenario(with_value(("name",), "x" * 200_000), PAPER_A.parent)
    assert s.name == "x" * 200_000
    s = parse_scenario(with_value(("seed",), 10**400), PAPER_A.parent)
    assert s.seed == 10**400 and all(0 <= lk.seed < 2**63 for lk in s.links)
    big = dict(gains_doc, agents=gains_doc["agents"] * 2000)
    n = len(gains_doc["agents"])
    assert _refused(gains_from_dict, big, scenario) == (
        f"agents[{n}].id: duplicate follower {gains_doc['agents'][0]['id']}")
