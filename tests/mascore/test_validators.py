"""mascore.validators (one rule per concept) and mascore.jsonio (one JSON rule)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from mascore import validators as val
from mascore.clock import ScenarioClock
from mascore.errors import ConfigError
from mascore.jsonio import dumps, float_of, to_json


class MyError(ConfigError):
    pass


def refused(fn, *args, match, **kw):
    with pytest.raises(ConfigError, match=match) as ei:
        fn(*args, **kw)
    assert "\n" not in str(ei.value)
    return ei.value


def test_run_id():
    assert val.run_id("run-1") == "run-1"
    for bad in ("", "a/b", "a*", "a?", "a#", "a$", "a b", None, 3):
        refused(val.run_id, bad, match=r"^--run-id: must be a non-empty key chunk")


def test_time_scale():
    assert val.time_scale(1) == 1.0 and val.time_scale(2.5) == 2.5
    for bad in (0.5, math.nan, math.inf, True, "2"):
        refused(val.time_scale, bad, "s", match=r"^s: must be a number >= 1, got ")
    with pytest.raises(ConfigError, match="scale: must be a number >= 1"):
        ScenarioClock(epoch_ns=1, scale=0.5)


def test_number():
    assert val.number(3, "x") == 3.0 and isinstance(val.number(np.float32(1.5), "x"), float)
    e = refused(val.number, "x", "links[4].profile.omega", match=r"must be a finite number")
    assert str(e) == "links[4].profile.omega: must be a finite number, got 'x'"
    for bad in (math.nan, math.inf, -math.inf, True, None, [1]):
        refused(val.number, bad, "f", match=r"^f: must be a finite number, got ")


def test_positive_and_nonnegative():
    assert val.positive(1e-9, "x") == 1e-9 and val.nonnegative(0, "x") == 0.0
    refused(val.positive, 0, "x", match=r"^x: must be > 0, got 0\.0$")
    refused(val.positive, math.inf, "x", match=r"^x: must be a finite number")
    refused(val.nonnegative, -1e-12, "x", match=r"^x: must be >= 0")
    refused(val.nonnegative, math.nan, "x", match=r"^x: must be a finite number")


def test_probability():
    assert val.probability(1, "p") == 1.0
    refused(val.probability, 1.5, "p", match=r"^p: must be a probability in \[0, 1\], got 1\.5$")
    refused(val.probability, -0.1, "p", match=r"^p: must be a probability")


def test_integer():
    assert val.integer(3, "n") == 3 and type(val.integer(np.int64(3), "n")) is int
    for bad in (True, False, 1.0, "1", None):
        refused(val.integer, bad, "n", match=r"^n: must be an integer, got ")
    refused(val.integer, -1, "n", minimum=0, match=r"^n: must be >= 0, got -1$")
    refused(val.integer, 120, "n", maximum=99, match=r"^n: must be <= 99, got 120$")


def test_boolean():
    assert val.boolean(False, "b") is False
    for bad in (0, 1, "true", None):
        refused(val.boolean, bad, "b", match=r"^b: must be true or false")


def test_string():
    assert val.string("ok", "s") == "ok" and val.string("", "s", nonempty=False) == ""
    refused(val.string, "", "s", match=r"^s: must be a non-empty string")
    refused(val.string, 3, "s", match=r"^s: must be a non-empty string, got 3$")
    refused(val.string, "a/b", "s", forbidden="/*", match=r"^s: must be a non-empty string without")


def test_choice():
    assert val.choice("fifo", "o", ("exact", "fifo")) == "fifo"
    assert val.choice(2, "a", (1, 2)) == 2
    refused(val.choice, "lifo", "o", ("exact", "fifo"),
            match=r"^o: must be one of exact, fifo, got 'lifo'$")
    refused(val.choice, True, "a", (1, 2), match=r"^a: must be one of 1, 2, got True$")
    refused(val.choice, 2.0, "a", (1, 2), match=r"^a: must be one of 1, 2")


def test_table_unknown_and_required_keys():
    t = {"a": 1, "b": 2}
    assert val.table(t, "w", ("a", "b", "c"), ("a",)) is t
    refused(val.table, t, "w", ("a",), match=r"^w\.b: unknown key \(allowed: a\)$")
    refused(val.table, t, "w", ("a", "b", "c"), ("c",), match=r"^w\.c: required$")
    refused(val.table, t, "", None, ("c",), match=r"^c: required$")
    refused(val.table, [1, 2], "w", match=r"^w: must be a table, got \[1, 2\]$")


def test_array():
    assert val.array((1, 2), "a") == [1, 2]
    refused(val.array, {}, "a", match=r"^a: must be an array")
    refused(val.array, [], "a", nonempty=True, match=r"^a: must be a non-empty array")
    refused(val.array, "x", "a", what="an array of tables", match=r"^a: must be an array of tables")


def test_matrix_shapes_and_entries():
    m = val.matrix([[1, 2, 3], [4, 5, 6]], "M", 2, 3)
    assert m.shape == (2, 3) and m.dtype == float
    refused(val.matrix, [[1, 2]], "K1", 1, 3, match=r"^K1: expected 1x3, got 1x2$")
    refused(val.matrix, [[1], [2]], "B", rows=3, why=" (the size of A)",
            match=r"^B: expected 3 rows \(the size of A\), got 2$")
    refused(val.matrix, [[1, 2]], "C", cols=3, match=r"^C: expected 3 columns, got 2$")
    refused(val.matrix, [[1, 2], [3]], "M", match=r"^M: rows must have one non-zero length")
    refused(val.matrix, [[]], "M", match=r"^M: rows must have one non-zero length")
    refused(val.matrix, [], "M", match=r"^M: must be a non-empty matrix")
    refused(val.matrix, [1, 2], "M", match=r"^M: must be a non-empty matrix")
    refused(val.matrix, [[1, math.nan]], "M", match=r"^M\[0\]\[1\]: must be a finite number, got nan$")
    refused(val.matrix, [[1, True]], "M", match=r"^M\[0\]\[1\]: must be a finite number, got True$")
    refused(val.matrix, [[1, 2]], "A", square=True, match=r"^A: must be square, got 1x2$")


def test_vector():
    assert val.vector([1, 2], "v", 2).tolist() == [1.0, 2.0]
    refused(val.vector, [1, 2], "x0", 3, why=" (the size of A)",
            match=r"^x0: expected 3 entries \(the size of A\), got 2$")
    refused(val.vector, [1, math.inf], "v", match=r"^v\[1\]: must be a finite number")
    refused(val.vector, [], "v", match=r"^v: must be a non-empty list of numbers")


def test_key_default_required_and_error_class():
    t = {"a": 2}
    assert val.key(t, "a", "w", val.positive) == 2.0
    assert val.key(t, "b", "w", val.positive, default=None) is None
    refused(val.key, t, "b", "w", val.positive, match=r"^w\.b: required$")
    refused(val.key, {"a": -1}, "a", "w", val.integer, minimum=0, match=r"^w\.a: must be >= 0")
    # the caller's error class
    with pytest.raises(MyError, match=r"^w\.b: required$"):
        val.key(t, "b", "w", val.number, error=MyError)
    for rule, bad in ((val.number, "x"), (val.integer, 1.5), (val.run_id, "a/b"),
                      (val.time_scale, 0.0), (val.matrix, [1]), (val.table, 3)):
        with pytest.raises(MyError):
            rule(bad, "f", error=MyError)


# --------------------------------------------------------------------------- jsonio


@dataclasses.dataclass(frozen=True)
class _Rec:
    a: float
    b: tuple


def test_to_json_rule():
    doc = {1: np.float64(np.nan), "inf": math.inf, "ninf": -np.inf, "arr": np.arange(3.0),
           "t": (np.int64(2), np.bool_(True)), "rec": _Rec(np.float32(0.5), (None, "s")),
           "obj": complex(1, 2)}
    out = to_json(doc)
    assert out == {"1": None, "inf": "inf", "ninf": "-inf", "arr": [0.0, 1.0, 2.0],
                   "t": [2, True], "rec": {"a": 0.5, "b": [None, "s"]}, "obj": "(1+2j)"}
    assert type(out["t"][0]) is int and type(out["t"][1]) is bool
    # dumps writes strict JSON: no NaN / Infinity tokens (which json.loads would accept),
    # the same document as to_json.  Checked by breaking dumps to json.dumps(v,
    # default=str) without to_json: it fails.
    text = dumps(doc)

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name} in {text}")

    assert json.loads(text, parse_constant=no_constants) == out
    assert dumps({"x": math.nan, "y": [np.inf, -math.inf]}) == '{"x": null, "y": ["inf", "-inf"]}'


def test_float_of_inverse():
    assert float_of(1) == 1.0 and math.isnan(float_of(None))
    assert float_of("inf") == math.inf and float_of("-inf") == -math.inf
    assert math.isnan(float_of("nan"))  # older gains files
    for v in (1.5, math.inf, -math.inf):
        assert float_of(to_json(v)) == v
    with pytest.raises(ConfigError, match=r"^m\.tau: must be a number"):
        float_of("far", "m.tau")
    with pytest.raises(ConfigError):
        float_of(True, "x")


def test_agent_and_monitor_configs_cannot_be_made_invalid(tmp_path):
    from agentd.daemon import RunConfig
    from agentd.monitor import MonitorConfig

    ok = dict(scenario="s.toml", agent=0, gains=None, run_id="r", epoch_ns=1)
    assert RunConfig(**ok).check().run_id == "r"
    for bad, msg in (({"run_id": "a/b"}, "--run-id: must be a non-empty key chunk"),
                     ({"time_scale": 0.5}, "--time-scale: must be a number >= 1"),
                     ({"tick_hz": math.nan}, "--tick-hz: must be a finite number"),
                     ({"duration": -1.0}, "--duration: must be > 0"),
                     ({"mode": "mesh"}, "--mode: must be one of client, peer"),
                     ({"rt_priority": 120}, r"--rt-priority: must be 0 \(off\) .. 99")):
        with pytest.raises(ConfigError, match=msg):
            RunConfig(**(ok | bad))
    mok = dict(scenario="s.toml", run_id="r", epoch_ns=1, summary=str(tmp_path / "s.json"))
    assert MonitorConfig(**mok).check().summary == mok["summary"]
    with pytest.raises(ConfigError, match="--run-id: must be"):
        MonitorConfig(**(mok | {"run_id": ""}))
    with pytest.raises(ConfigError, match="--summary: directory"):
        MonitorConfig(**(mok | {"summary": "/nonexistent/dir/s.json"}))
