"""Delay profiles: values, clipping, bounds, traces and strict parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mascore.errors import ConfigError
from scenario.profiles import Constant, Sinusoid, Sum, Trace, parse_profile
from scenario_cases import BAD_PROFILES


def test_constant():
    p = parse_profile({"kind": "constant", "value": 0.5})
    assert isinstance(p, Constant)
    assert p.tau(0.0) == 0.5 and p.tau(123.4) == 0.5
    assert p.bounds() == (0.5, 0.5)
    np.testing.assert_array_equal(p.tau_array(np.array([0.0, 1.0])), [0.5, 0.5])


def test_sin_matches_formula_and_paper_link_2_4():
    p = parse_profile({"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0})
    assert isinstance(p, Sinusoid)
    for t in (0.0, 0.3, 1.7, 250.0):
        assert p.tau(t) == pytest.approx(6.0 + 4.0 * math.sin(2.0 * t), abs=1e-12)
    assert p.bounds() == (2.0, 10.0)
    ts = np.linspace(0, 40, 1001)
    np.testing.assert_allclose(p.tau_array(ts), 6 + 4 * np.sin(2 * ts), atol=1e-12)


def test_cos_with_phase():
    p = parse_profile({"kind": "cos", "offset": 0.5, "amp": 0.1, "omega": 0.5, "phase": 0.25})
    for t in (0.0, 1.0, 9.0):
        assert p.tau(t) == pytest.approx(0.5 + 0.1 * math.cos(0.5 * t + 0.25), abs=1e-12)
    assert p.to_table() == {"kind": "cos", "offset": 0.5, "amp": 0.1, "omega": 0.5,
                            "phase": 0.25}


def test_clipped_at_zero():
    p = parse_profile({"kind": "sin", "offset": 0.0, "amp": 1.0, "omega": 1.0})
    assert p.tau(-math.pi / 2 + 2 * math.pi) == 0.0
    assert np.all(p.tau_array(np.linspace(0, 20, 500)) >= 0.0)
    assert p.bounds() == (0.0, 1.0)


def test_bounds_on_short_horizon_are_exact():
    p = Sinusoid(offset=6.0, amp=5.0, omega=0.1)
    lo, hi = p.bounds(horizon=5.0)
    ts = np.linspace(0, 5.0, 100001)
    vals = p.tau_array(ts)
    assert lo == pytest.approx(vals.min(), abs=1e-9)
    assert hi == pytest.approx(vals.max(), abs=1e-7)
    # The paper's largest delay, 6 + 5 sin(0.1 t), reaches 11 s within 400 s.
    assert p.bounds(400.0) == (1.0, 11.0)


def test_sum_of_terms():
    p = parse_profile({"kind": "sum", "terms": [
        {"kind": "constant", "value": 6.0},
        {"kind": "sin", "amp": 1.0, "omega": 0.5},
        {"kind": "cos", "amp": 0.5, "omega": 3.0},
    ]})
    assert isinstance(p, Sum)
    t = 2.2
    assert p.tau(t) == pytest.approx(6 + math.sin(0.5 * t) + 0.5 * math.cos(3 * t))
    lo, hi = p.bounds()
    assert (lo, hi) == (4.5, 7.5)  # an enclosure of the true range
    vals = p.tau_array(np.linspace(0, 100, 10001))
    assert vals.min() >= lo and vals.max() <= hi


def test_trace_interpolates_and_holds(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("t,tau\n# comment\n1.0,2.0\n3.0,4.0\n4.0,1.0\n")
    p = parse_profile({"kind": "trace", "file": "d.csv"}, base_dir=tmp_path)
    assert isinstance(p, Trace)
    assert p.tau(0.0) == 2.0            # held before the first row
    assert p.tau(2.0) == pytest.approx(3.0)
    assert p.tau(3.5) == pytest.approx(2.5)
    assert p.tau(10.0) == 1.0           # held after the last row
    np.testing.assert_allclose(p.tau_array(np.array([0.0, 2.0, 3.5, 10.0])),
                               [2.0, 3.0, 2.5, 1.0])
    assert p.bounds() == (1.0, 4.0)
    assert p.bounds(2.0) == (2.0, 3.0)
    assert p.to_table() == {"kind": "trace", "file": "d.csv"}
    assert parse_profile(p.to_table(), base_dir=tmp_path) == p


@pytest.mark.parametrize("text, msg", [
    ("1,2\n1,3\n", "increase strictly"),
    # the whole message, both forms (a single negative row; a run of them, from its start)
    ("0,1\n1,-2\n2,1\n", r"^profile: goes negative \(-2\.000 s at t = 1\.000 s\); "
                          r"set clip = true to clip it to 0 on purpose$"),
    ("0,1\n1,-1\n2,-3\n3,1\n", r"^profile: goes negative \(from t = 1\.000 s, -3\.000 s at "
                               r"t = 2\.000 s\); set clip = true to clip it to 0 on purpose$"),
    ("1;2\n", "expected 't,tau'"),
    ("t,tau\n", "no 't,tau' rows"),
    ("1,2\nx,y\n", "not numbers"),
])
def test_trace_rejects_bad_files(tmp_path, text, msg):
    """Checked by breaking negative_message to say "dips below zero" for "goes negative":
    the negative-trace cases fail."""
    (tmp_path / "d.csv").write_text(text)
    with pytest.raises(ConfigError, match=msg):
        parse_profile({"kind": "trace", "file": "d.csv"}, base_dir=tmp_path)


def test_trace_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"^profile\.file: cannot read"):
        parse_profile({"kind": "trace", "file": "nope.csv"}, base_dir=tmp_path)


@pytest.mark.parametrize("table, msg", BAD_PROFILES)
def test_parse_errors_name_the_field(table, msg):
    with pytest.raises(ConfigError, match=msg):
        parse_profile(table, where="p")


@pytest.mark.parametrize("table", [
    {"kind": "constant", "value": 0.5},
    {"kind": "sin", "offset": 6.0, "amp": 4.0, "omega": 2.0},
    {"kind": "cos", "offset": 0.5, "amp": 0.3, "omega": 0.1, "phase": 1.0},
    {"kind": "sum", "terms": [{"kind": "constant", "value": 1.0},
                              {"kind": "sin", "offset": 0.0, "amp": 1.0, "omega": 1.0}]},
])
def test_round_trip(table):
    p = parse_profile(table)
    assert parse_profile(p.to_table()) == p


def test_negative_profile_refused_with_time_and_value():
    # 2 + 4 sin(t) first drops below 0 at t = pi + asin(1/2) and reaches -2 at 3 pi / 2.
    table = {"kind": "sin", "offset": 2.0, "amp": 4.0, "omega": 1.0}
    with pytest.raises(ConfigError) as exc:
        parse_profile(table, where="links[3].profile", horizon=400.0)
    msg = str(exc.value)
    assert msg == ("links[3].profile: goes negative (from t = 3.666 s, -2.000 s at "
                   "t = 4.712 s); set clip = true to clip it to 0 on purpose")
    # Within a horizon that ends before the dip, the same formula is a valid delay.
    assert parse_profile(table, horizon=3.0).tau(1.0) == pytest.approx(2 + 4 * math.sin(1.0))


def test_negative_offset_refused_at_t0():
    with pytest.raises(ConfigError, match=r"^p: goes negative \(from t = 0\.000 s, -10\.000 s at t = 4\.712 s\)"):
        parse_profile({"kind": "sin", "offset": -6.0, "amp": 4.0, "omega": 1.0}, where="p",
                      horizon=10.0)


def test_clip_true_accepts_and_clips_on_purpose():
    table = {"kind": "sin", "offset": -6.0, "amp": 4.0, "omega": 1.0, "clip": True}
    p = parse_profile(table, horizon=400.0)
    assert p.clip and p.tau(1.0) == 0.0
    assert p.to_table()["clip"] is True and parse_profile(p.to_table()) == p
    assert "clip" not in parse_profile({"kind": "constant", "value": 1.0}).to_table()


def test_clip_only_on_the_top_table():
    with pytest.raises(ConfigError, match=r"^p\.terms\[1\]\.clip: only allowed on the profile"):
        parse_profile({"kind": "sum", "clip": True, "terms": [
            {"kind": "constant", "value": 1.0},
            {"kind": "sin", "amp": 2.0, "omega": 1.0, "clip": True}]}, where="p")
    with pytest.raises(ConfigError, match=r"^p\.clip: must be"):
        parse_profile({"kind": "constant", "value": 1.0, "clip": "yes"}, where="p")


def test_sum_checked_as_a_whole():
    table = {"kind": "sum", "terms": [{"kind": "constant", "value": 1.0},
                                      {"kind": "sin", "amp": 2.0, "omega": 1.0}]}
    with pytest.raises(ConfigError, match=r"-1\.000 s at t = 4\.712 s"):
        parse_profile(table, where="p", horizon=10.0)
    assert parse_profile(dict(table, clip=True), horizon=10.0).bounds(10.0) == (0.0, 3.0)


def test_negative_trace_accepted_with_clip(tmp_path):
    (tmp_path / "d.csv").write_text("0,1\n1,-2\n2,1\n")
    p = parse_profile({"kind": "trace", "file": "d.csv", "clip": True}, base_dir=tmp_path)
    assert p.tau(1.0) == 0.0 and p.tau(0.0) == 1.0
