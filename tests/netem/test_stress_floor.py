"""The proxy beside its floor, and the ceiling search, on synthetic results (no processes)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from mascore.errors import ConfigError
from netem.stress import StressConfig, parse_impairments
from netem.stress.ceiling import Criteria, failures, next_rate, search_ceiling
from netem.stress.paired import Paired, check_ratio_options, floor_config
from netem.stress.report import StressResult


def result(rate=5000.0, p50=0.5, p99=2.0, lost=0, throughput=None, cpu=0.5, direct=False,
           source="receiver", measured=1000) -> StressResult:
    return StressResult(
        links=10, rate=rate, shards=0 if direct else 1, duration=3.0, direct=direct,
        payload_bytes=91, sent=int(3 * rate), received=int(3 * rate) - lost, lost=lost,
        duplicates=0, reordered=0, throughput=rate if throughput is None else throughput,
        p50_ms=p50, p99_ms=p99, max_ms=2 * p99, mean_ms=p50, measured=measured,
        error_source=source, topology="direct" if direct else "proxy-router", cpu_share=cpu)


def test_the_floor_is_the_same_run_without_the_proxy():
    cfg = StressConfig.from_options(links=7, rate=1234.0, payload=200, duration=2.5, warmup=0.4,
                                    profile="constant:0.05", spin_us=20.0, receive="channel",
                                    loss='{"model": "bernoulli", "p": 0.1}')
    f = floor_config(cfg)
    assert f.direct and f.impairments.to_table() == {} and f.topology == "direct"
    assert (f.links, f.rate, f.payload_bytes, f.duration, f.warmup) == (7, 1234.0,
                                                                        cfg.payload_bytes, 2.5, 0.4)
    assert f.spin_us is None and f.receive is None
    # Both paths cross two Zenoh hops; several shards need a router between them.
    assert cfg.topology == "proxy-router" and cfg.hops == f.hops == 2
    assert dataclasses.replace(cfg, shards=2).hops == 4


def test_ratio_compares_receiver_errors_and_the_verdict():
    pair = Paired(floor=result(p50=0.4, p99=2.0, direct=True), proxy=result(p50=0.6, p99=2.8))
    assert pair.comparable
    assert pair.ratio_p99 == pytest.approx(1.4) and pair.ratio_p50 == pytest.approx(1.5)
    assert pair.within_ratio(1.5) and not pair.within_ratio(1.3)
    text = pair.summary()
    assert "floor (publisher -> router -> receiver" in text
    assert "proxy (publisher -> proxy (the router) -> receiver)" in text
    assert "p50 1.50x, p99 1.40x" in text
    d = pair.to_json()
    assert d["p99_ms"] == 2.8 and d["floor"]["p99_ms"] == 2.0
    assert d["ratio_p99"] == pytest.approx(1.4)
    assert d["floor"]["direct"] and "proxy_stats" not in d["floor"]
    # A floor that lost messages is no floor to be within.
    assert not Paired(result(p99=2.0, lost=3, direct=True), result(p99=2.0)).within_ratio(10.0)
    # With jitter the proxy's error is its own: no ratio, never within.
    jit = Paired(result(direct=True), result(source="proxy"))
    assert not jit.comparable and math.isnan(jit.ratio_p99) and not jit.within_ratio(100.0)
    assert "not formed" in jit.summary()


@pytest.mark.parametrize("kw, floor, ratio, msg", [
    ({}, True, 0.0, "--budget-ratio: must be a number > 0, got 0.0"),
    ({}, True, math.inf, "--budget-ratio: must be a number > 0, got inf"),
    ({"direct": True}, False, 1.5, "--budget-ratio: compares the proxy with its floor; not "
                                   "with --direct"),
    ({}, False, 1.5, "--budget-ratio: needs the floor; not with --no-floor"),
    ({"jitter": '{"dist": "normal", "scale": 0.002}'}, True, 1.5,
     "--budget-ratio: with --jitter the proxy's error is its own"),
])
def test_bad_ratio_options_name_the_option(kw, floor, ratio, msg):
    cfg = StressConfig.from_options(**kw)
    with pytest.raises(ConfigError) as ei:
        check_ratio_options(cfg, floor=floor, budget_ratio=ratio)
    assert str(ei.value).startswith(msg) and "\n" not in str(ei.value)
    check_ratio_options(cfg, floor=floor, budget_ratio=None)     # no budget: nothing to refuse


def test_the_schedule_alternates_the_paths_and_waits_out_the_proxys_delays():
    from netem.stress.schedule import SETTLE, segments, warm_offset

    s = segments(("floor", "proxy"), 5.0, 0.5, 0.07)
    assert [x.path for x in s] == ["floor", "proxy"] * 10
    assert sum(x.length for x in s if x.path == "proxy") == pytest.approx(5.0)
    assert sum(x.length for x in s if x.path == "floor") == pytest.approx(5.0)
    for a, b in zip(s, s[1:]):    # the proxy's last releases are out before the floor sends
        gap = b.start - a.end
        assert gap == pytest.approx(SETTLE + (0.07 if a.path == "proxy" else 0.0))
    # Each path leaves out its own first second of traffic.
    assert warm_offset(s, "floor", 1.0) == pytest.approx(s[2].end)
    assert warm_offset(s, "proxy", 1.0) == pytest.approx(s[3].end)
    assert warm_offset(s, "proxy", 0.2) == pytest.approx(s[1].start + 0.2)
    # Long delays: one segment each, the floor first.
    s = segments(("floor", "proxy"), 5.0, 0.5, 6.0)
    assert [(x.path, round(x.length, 6)) for x in s] == [("floor", 5.0), ("proxy", 5.0)]
    # One path alone: one segment.
    assert segments(("proxy",), 3.0, 0.5, 0.07) == (segments(("proxy",), 3.0, 0.5, 0.07)[0],)
    assert segments(("proxy",), 3.0, 0.5, 0.07)[0].length == 3.0
    with pytest.raises(ConfigError, match=r"^--segment: must be > 0 seconds, got 0$"):
        StressConfig(segment=0)


def test_failures_name_each_reason():
    crit = Criteria(p99_ms=20.0, budget_ratio=1.5)
    floor = result(p99=2.0, direct=True)
    assert failures(result(p99=2.9), floor, crit) == ()
    got = failures(result(p99=25.0, lost=2, throughput=4000.0, cpu=0.97), floor, crit)
    assert got == ("lost 2, copies missing 0",
                   "throughput 4000 msg/s below 97 % of the rate (a backlog)",
                   "p99 25.000 ms above 20 ms", "proxy CPU 97 % of one core",
                   "p99 ratio to the floor 12.50x above 1.5x")
    host = failures(result(), result(throughput=3000.0, direct=True), Criteria())
    assert host[0].startswith("the bare transport itself lost 0 and carried 3000 msg/s")
    assert failures(result(p99=float("nan")), None, Criteria()) == (
        "p99 nan ms above 20 ms",)


def test_next_rate_doubles_then_bisects():
    assert next_rate(1000, 0, None) == 1000
    assert next_rate(1000, 4000, None) == 8000
    assert next_rate(1000, 0, 1000) is None                  # the first rate failed
    assert next_rate(1000, 4000, 8000) == 6000
    assert next_rate(1000, 6000, 8000) == 7000
    assert next_rate(1000, 7000, 8000) == 7500
    assert next_rate(1000, 7500, 8000) is None                # within 10 %


def test_search_stops_at_the_first_rate_the_proxy_cannot_keep_up_with():
    shards = []

    def fake(cfg):   # the proxy keeps up to 6,500 msg/s; the floor always does
        shards.append(cfg.shards)
        return (result(rate=cfg.rate, p99=1.2 if cfg.rate <= 6500 else 80.0,
                       cpu=min(1.0, cfg.rate / 7000)),
                result(rate=cfg.rate, p99=1.0, direct=True))

    lines = []
    c = search_ceiling(StressConfig(shards=2), Criteria(), measure=fake, on_step=lines.append)
    assert [s.rate for s in c.steps] == [1000, 2000, 4000, 8000, 6000, 7000, 6500]
    assert c.sustained == 6500
    assert c.reason.startswith("at 7000 msg/s: p99 80.000 ms above 20 ms; proxy CPU 100 %")
    assert shards == [2] * 7 and len(lines) == 7          # every run with the shards asked
    assert "NOT sustained" in c.steps[3].line() and c.steps[0].line().endswith("sustained")
    assert c.report().startswith("ceiling, 2 proxy shards: 6500 msg/s sustained")
    assert c.to_json()["shards"] == 2

    def host(cfg):   # the bare transport itself cannot carry 4,000 msg/s
        return (result(rate=cfg.rate, throughput=min(cfg.rate, 3000.0)),
                result(rate=cfg.rate, throughput=min(cfg.rate, 3000.0), direct=True))

    c = search_ceiling(StressConfig(), measure=host)
    assert [s.rate for s in c.steps] == [1000, 2000, 4000] and c.sustained == 2000
    assert c.report().startswith("ceiling, one proxy process: 2000 msg/s sustained")
    assert "the bare transport itself failed: the host's limit" in c.reason
    with pytest.raises(ConfigError, match=r"^--ceiling-from: must be a rate > 0, got 0$"):
        search_ceiling(StressConfig(), start=0, measure=host)
    with pytest.raises(ConfigError, match=r"^--ceiling-p99-ms: must be a number > 0"):
        Criteria(p99_ms=-1.0)


def test_generated_scenario_admits_the_rate_per_link():
    """5,000 msg/s on 10 links is 500 Hz a link, above the default 200 Hz tick rate."""
    import tomllib

    from netem.config import parse_config
    from scenario.profiles import Constant
    from netem.stress import scenario_toml
    from netem.wiring import time_grid

    for per_link in (0.5, 100.0, 500.0, 3333.3):
        cfg = parse_config(tomllib.loads(scenario_toml(10, Constant(0.05), per_link, 5.0)))
        assert cfg.publish_hz == max(per_link, 1.0)
        time_grid(cfg.tick_hz, cfg.publish_hz)          # what netem run checks


def test_throughput_is_over_the_paths_own_traffic_and_a_backlog_lowers_it():
    from mascore import wire
    from netem.stress import RunReadings, analyse
    from netem.stress.orchestrate import _deliveries

    ms = 1_000_000
    cfg = StressConfig(links=1, rate=100.0, duration=1.0, direct=True)
    sent = [wire.pack("r", "obs", 0, q, q * 10 * ms, [0.5]) for q in range(100)]

    def run(late_ns):
        arr = [(q * 10 * ms + late_ns(q), "mas/r/raw/obs/0", p) for q, p in enumerate(sent)]
        return analyse(_deliveries(arr), {"sent": 100, "per_src": {0: 100}}, {}, cfg,
                       RunReadings(traffic_s=1.0, due_by_ns=1000 * ms))

    # Sent over 1 s (however long the other path's segments between): 100 msg/s.
    assert run(lambda q: ms).throughput == pytest.approx(100.0)
    # A backlog: the last arrivals half a second after they were due.
    r = run(lambda q: ms + q * 5 * ms)
    assert r.throughput == pytest.approx(100 / 1.486)    # last at 1.486 s, due by 1 s
    # A bundle's items are each an arrival, with the bundle's time.
    items = [("obs", 0, sent[0]), ("obs", 0, sent[1])]
    got = _deliveries([(7, "mas/r/link/in/1", wire.pack_bundle(items))])
    assert got == [(7, sent[0]), (7, sent[1])]
