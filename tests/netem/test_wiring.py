"""The one wiring of every driver: time grid, routes and keys, computed once."""

from __future__ import annotations

import pytest

from mascore import validators, wire
from mascore.errors import ConfigError
from scenario.links import parse_links
from netem.wiring import build_wiring, publish_every, time_grid


def test_time_grid_is_integer_ns():
    g = time_grid(300.0, 100.0, 1.0)
    assert g.dt_ns == 3_333_333 and isinstance(g.dt_ns, int)
    assert g.dt == g.dt_ns * 1e-9 and g.publish_every == 3
    assert [g.t_ns(k) for k in (0, 1, 3000)] == [0, 3_333_333, 9_999_999_000]
    assert g.ticks(1.0) == 301                       # 0 .. 300 ticks: 300 * dt_ns < 1 s
    g = time_grid(200.0, 100.0, 5.0)
    assert g.dt_ns == 25_000_000 and g.publish_every == 2 and g.ticks(0.1) == 5
    assert publish_every(200.0, 90.0) == 2 and publish_every(100.0, 100.0) == 1


@pytest.mark.parametrize("args, msg", [
    ((100.0, 200.0, 1.0), "publish_hz: 200.0 exceeds the tick rate 100.0"),
    ((0.0, 1.0, 1.0), "tick_hz: must be > 0, got 0.0"),
    ((100.0, float("nan"), 1.0), "publish_hz: must be a finite number, got nan"),
    ((100.0, 10.0, 0.5), "time_scale: must be a number >= 1, got 0.5"),
    ((True, 10.0, 1.0), "tick_hz: must be a finite number, got True"),
])
def test_time_grid_refusals_name_the_field(args, msg):
    with pytest.raises(ConfigError) as e:
        time_grid(*args)
    assert str(e.value) == msg


def links():
    c = {"kind": "constant", "value": 0.1}
    return parse_links([
        {"kind": "obs", "src": 0, "dst": 1, "profile": c},
        {"kind": "obs", "src": 0, "dst": 2, "profile": c},
        {"kind": "obs", "src": 1, "dst": 2, "profile": c},
        {"kind": "act", "src": 1, "dst": 1, "profile": c},
        {"kind": "act", "src": 2, "dst": 2, "profile": c},
    ], base_dir=None, seed=1)


def test_routes_keys_and_fanout():
    w = build_wiring("r", links(), time_grid(100.0, 50.0))
    r = w.route("obs/0/2")
    assert (r.kind, r.src, r.dst) == ("obs", 0, 2)
    assert r.raw_key == wire.raw_key("r", "obs", 0) == "mas/r/raw/obs/0"
    assert r.link_key == wire.link_key("r", "obs", 0, 2) == "mas/r/link/obs/0/2"
    # one raw key feeds every link of its sender
    assert [x.link for x in w.fanout[("obs", 0)]] == ["obs/0/1", "obs/0/2"]
    assert [x.link for x in w.fanout[("act", 1)]] == ["act/1/1"]
    # what each agent subscribes to, and from whom it accepts messages
    assert [x.link_key for x in w.in_links(2)] == ["mas/r/link/obs/0/2", "mas/r/link/obs/1/2",
                                                  "mas/r/link/act/2/2"]
    assert w.in_links(0) == () and w.senders(2) == {0: 1, 1: 1, 2: 1}
    # one period bundle (obs and act) and telemetry per agent
    assert w.out_keys(0) == ("mas/r/raw/out/0", "mas/r/tel/0")
    assert w.out_keys(2) == ("mas/r/raw/out/2", "mas/r/tel/2")
    assert w.out_key("tel", 2) == "mas/r/tel/2" and w.out_key("act", 2) == "mas/r/raw/out/2"
    assert w.out_key("obs", 2) == "mas/r/raw/out/2"
    # the proxy's subscriptions: every sender (counting bad keys) or its shard's senders,
    # single messages and period bundles
    assert w.raw_subscriptions(every_sender=True) == (
        "mas/r/raw/act/*", "mas/r/raw/obs/*", "mas/r/raw/out/*")
    assert w.raw_subscriptions(every_sender=False) == (
        "mas/r/raw/act/1", "mas/r/raw/act/2", "mas/r/raw/obs/0", "mas/r/raw/obs/1",
        "mas/r/raw/out/0", "mas/r/raw/out/1", "mas/r/raw/out/2")
    with pytest.raises(KeyError):
        w.route("obs/2/1")


def test_key_expressions():
    assert wire.raw_expr("r") == "mas/r/raw/*/*" and wire.raw_expr("r", "obs") == "mas/r/raw/obs/*"
    assert wire.link_expr("r") == "mas/r/link/**"
    assert wire.link_expr("r", "obs") == "mas/r/link/obs/**"
    assert wire.tel_expr("r") == "mas/r/tel/*" and wire.stats_expr("r") == "mas/r/netem/stats/*"
    assert wire.alive_expr("r") == "mas/r/alive/*" and wire.run_expr("r") == "mas/r/**"
    for bad in ("", "a/b", "a*", "a b", "x?"):
        with pytest.raises(ConfigError, match="^--run-id: must be a non-empty key chunk"):
            validators.run_id(bad)
