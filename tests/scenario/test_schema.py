"""The scenario schema: its generated files are current, and the JSON Schema agrees with the
parser on every scenario and every bad-input case.

The JSON Schema is checked with ``jsonschema``, the reference validator, not with our code:
a check by the code that generated it would test the schema against itself.
"""

from __future__ import annotations

import copy
import math
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.generate import GenerateParams, generate
from mascore.errors import ConfigError
from mascore.files import read_document
from scenario import parse_scenario, schema
from scenario_cases import BAD_FAULTS, BAD_FILES, BAD_LINKS, BAD_PROFILES, BEYOND_SCHEMA

ROOT = Path(__file__).resolve().parents[2]
SCN = ROOT / "deploy" / "scenarios"
SHIPPED = ROOT / "scenario" / "mas-scenario.schema.json"
DOC = ROOT / "docs" / "scenario.md"


def doc(name: str) -> dict:
    return read_document(SCN / f"{name}.toml", "toml", "scenario", ConfigError)


@pytest.fixture(scope="module")
def validator():
    s = schema.json_schema()
    jsonschema.Draft202012Validator.check_schema(s)
    return jsonschema.Draft202012Validator(s)


def schema_refuses(validator, d) -> bool:
    return any(True for _ in validator.iter_errors(d))


def parser_refuses(d) -> str | None:
    try:
        parse_scenario(copy.deepcopy(d), base_dir=SCN)
    except ConfigError as exc:
        return str(exc)
    return None


# --------------------------------------------------------------------------- generated files


def test_the_shipped_json_schema_is_current():
    assert SHIPPED.read_text() == schema.json_text(), (
        "scenario/mas-scenario.schema.json is stale: python -m scenario schema -o "
        "scenario/mas-scenario.schema.json")


def test_the_field_reference_in_the_docs_is_current():
    text = DOC.read_text()
    m = re.search(r"<!-- reference: begin.*?-->\n(.*?)<!-- reference: end -->", text, re.S)
    assert m, "docs/scenario.md has no generated reference block"
    assert m.group(1) == schema.reference(), (
        "docs/scenario.md's field reference is stale: python -m scenario reference")


def test_the_command_prints_what_is_shipped():
    out = subprocess.run([sys.executable, "-m", "scenario", "schema"], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout
    assert out == SHIPPED.read_text()


def test_editors_find_the_schema_from_each_shipped_scenario():
    for f in SCN.glob("*.toml"):
        first = f.read_text().splitlines()[0]
        assert first == "#:schema ../../scenario/mas-scenario.schema.json", f
        assert (f.parent / first.split()[1]).resolve() == SHIPPED


def test_every_table_of_the_schema_documents_its_keys():
    rows = schema.reference().splitlines()[2:]
    assert len(rows) > 100
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split(" | ")]
        assert cells[0].startswith("`") and cells[2], r


# --------------------------------------------------------------------------- valid files


def _valid_documents():
    out = [(n, doc(n)) for n in ("paper_a", "paper_b", "paper_c", "homogeneous")]
    for n, seed in ((3, 1), (16, 2), (32, 5)):
        out.append((f"generated n={n}", generate(GenerateParams(followers=n, seed=seed))))
    d = doc("paper_a")
    d["faults"] = [
        {"kind": "kill", "target": "agent3", "at": 120.0, "down": 3.0},
        {"kind": "hang", "target": "netem", "at": 10.0},
        {"kind": "outage", "links": ["obs/2/3"], "start": 100.0, "stop": 130.0},
        {"kind": "partition", "agents": [3, 4], "others": [2], "start": 150.0, "stop": 180.0},
        {"kind": "profile", "links": ["obs/0/1"], "at": 250.0,
         "profile": {"kind": "sum", "terms": [{"kind": "constant", "value": 6.0},
                                              {"kind": "sin", "amp": 1.0, "omega": 0.5}]}},
        {"kind": "loss", "links": ["obs/1/2"], "start": 300.0, "stop": 310.0, "p": 0.5}]
    d["semantics"] = "network"
    d["links"][0].update(jitter={"dist": "pareto", "scale": 0.001, "shape": 2.0, "cap": 0.01},
                         loss={"model": "gilbert", "p_gb": 0.01, "p_bg": 0.3},
                         duplicate=0.01, ordering="fifo", seed=7, queue_limit=2048)
    d["runtime"]["supervision"] = {"agents": "always", "window": 60.0, "watchdog": 0.0}
    out.append(("every optional key", d))
    return out


@pytest.mark.parametrize("name, d", _valid_documents(), ids=lambda v: v if isinstance(v, str)
                         else "")
def test_the_schema_accepts_every_valid_scenario(validator, name, d):
    assert parser_refuses(d) is None
    errors = [f"{e.json_path}: {e.message[:120]}" for e in validator.iter_errors(d)]
    assert not errors, errors


# --------------------------------------------------------------------------- bad inputs


def _bad_cases():
    for cid, base, mutate, field in BAD_FILES:
        d = doc(base)
        mutate(d)
        yield cid, d, field
    for k, (table, msg) in enumerate(BAD_LINKS):
        d = doc("paper_a")
        d["links"][0] = copy.deepcopy(table)      # links[0] is obs 0 -> 1, as the base
        yield f"link {k}", d, "links[0]"
    for k, (table, msg) in enumerate(BAD_PROFILES):
        d = doc("paper_a")
        d["links"][0]["profile"] = copy.deepcopy(table)
        yield f"profile {k}", d, "links[0].profile"
    for k, (table, msg) in enumerate(BAD_FAULTS):
        d = doc("paper_a")
        d["faults"] = [copy.deepcopy(table)]
        yield f"fault {k}", d, "faults[0]"


BAD = list(_bad_cases())


def test_the_beyond_list_names_only_cases_that_exist():
    assert BEYOND_SCHEMA <= {cid for cid, _, _ in BAD}


@pytest.mark.parametrize("cid, d, field", BAD, ids=[c for c, _, _ in BAD])
def test_schema_and_parser_agree_on_every_bad_input(validator, cid, d, field):
    msg = parser_refuses(d)
    assert msg is not None and msg.startswith(field.split("[")[0]), (cid, msg)
    assert "\n" not in msg
    if cid in BEYOND_SCHEMA:
        assert not schema_refuses(validator, d), f"{cid}: the schema now refuses it; " \
                                                  "remove it from BEYOND_SCHEMA"
    else:
        assert schema_refuses(validator, d), f"{cid}: the parser refuses it ({msg}), the " \
                                              "schema does not"


# --------------------------------------------------------------------------- random edits

_LEAVES = []


def _leaves(v, path):
    if isinstance(v, dict):
        for k, x in v.items():
            _leaves(x, path + [k])
    elif isinstance(v, list) and v and not all(isinstance(x, (int, float)) for x in v):
        for k, x in enumerate(v):
            _leaves(x, path + [k])
    else:
        _LEAVES.append(path)


_leaves(doc("paper_a"), [])
_VALUES = st.one_of(st.booleans(), st.integers(-3, 3), st.floats(allow_nan=False,
                    allow_infinity=False, width=32), st.text(max_size=4),
                    st.just([]), st.just({}), st.just([[1.0]]), st.just("__delete__"))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_LEAVES), _VALUES)
def test_what_the_schema_refuses_the_parser_refuses(path, value):
    """One random key of paper_a set to a random value: the schema is never stricter than the
    parser (what it refuses, the parser refuses)."""
    d = doc("paper_a")
    *head, last = path
    t = d
    for k in head:
        t = t[k]
    if value == "__delete__":
        del t[last]
    else:
        t[last] = value
    v = jsonschema.Draft202012Validator(schema.json_schema())
    if schema_refuses(v, d):
        assert parser_refuses(d) is not None, (path, value)
    assert not (isinstance(value, float) and math.isnan(value))
