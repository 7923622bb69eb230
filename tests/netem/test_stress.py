"""``netem stress``'s accounting and options, on synthetic observations (no processes)."""

from __future__ import annotations

import math
import tomllib

import pytest

from mascore import wire
from netem.config import parse_config
from mascore.errors import ConfigError
from scenario.links import JitterSpec, LossSpec
from scenario.profiles import Constant, Sinusoid
from netem.stress import (Impairments, RunReadings, StressConfig, analyse, parse_impairments,
                          scenario_toml)

MS = 1_000_000


def observe(n, *, late_ns=300_000, profile=Constant(0.02), lost=(), copies=(), src=0,
            period_ns=10 * MS, fifo=False):
    """Arrivals of ``n`` messages from ``src``, each ``late_ns`` after its target."""
    arrivals = []
    prev = 0
    for q in range(n):
        t = q * period_ns
        target = t + int(profile.tau(t * 1e-9) * 1e9)
        if fifo:
            target = prev = max(target, prev)
        if q in lost:
            continue
        for _ in range(2 if q in copies else 1):
            arrivals.append((target + late_ns, wire.pack("r", "obs", src, q, t, [0.5])))
    return arrivals


def stats(n_in, dropped=0, dup=0, error=None, link="obs/0/1", final=True):
    err = error or {"count": 0, "mean_ns": math.nan, "min_ns": math.nan, "max_ns": math.nan,
                    "p50_ns": math.nan, "p99_ns": math.nan}
    return {"final": final,
            "links": {link: {"in": n_in, "out": n_in - dropped + dup, "dropped_loss": dropped,
                             "duplicated": dup, "dropped_overflow": 0, "error": err}}}


def run(arrivals, sent, proxy, imp=Impairments(), profile=Constant(0.02), **readings):
    cfg = StressConfig(links=1, rate=100.0, shards=1, duration=1.0, profile=profile,
                       impairments=imp)
    return analyse(arrivals, {"sent": sent, "per_src": {0: sent}}, proxy, cfg,
                   RunReadings(**readings))


def test_no_impairments_every_message_counts():
    r = run(observe(100), 100, {"0/1": stats(100)})
    assert (r.sent, r.received, r.lost, r.duplicates, r.missing_copies) == (100, 100, 0, 0, 0)
    assert r.error_source == "receiver" and r.measured == 100
    assert r.p50_ms == pytest.approx(0.3) and r.p99_ms == pytest.approx(0.3)
    assert r.min_ms == pytest.approx(0.3)
    assert r.ok(1.0) and not r.ok(0.1)
    rep = r.report()
    assert "sent 100, received 100, lost 0, duplicates 0" in rep
    assert "release error (receiver - target) over 100 msgs, against the jitter-free target" in rep
    assert "loss:" not in rep and "impairments" not in rep
    # One message missing without any loss configured is a failure.
    r = run(observe(100, lost={7}), 100, {"0/1": stats(100)})
    assert r.lost == 1 and not r.ok(1.0) and r.missing == ((0, 7),)
    assert "not received (src:seq): 0:7" in r.report()


def test_configured_loss_is_not_a_failure_but_unexpected_loss_is():
    imp = parse_impairments(loss='{"model": "bernoulli", "p": 0.1}')
    dropped = set(range(0, 100, 10))
    r = run(observe(100, lost=dropped), 100, {"0/1": stats(100, dropped=10)}, imp)
    assert r.received == 90 and r.dropped_loss == 10 and r.lost == 0 and r.ok(1.0)
    assert r.loss_configured == pytest.approx(0.1)
    rep = r.report()
    assert "impairments on every link: loss model=bernoulli p=0.1" in rep
    assert "lost 0 (unexpected; 10 dropped by the configured loss)" in rep
    assert ("loss: configured 10.00 % (long-run mean), proxy dropped 10 of 100 (10.00 %), "
            "receiver missed 10 of 100 (10.00 %)") in rep
    # Two more missing than the proxy dropped: unexpected.
    r = run(observe(100, lost=dropped | {3, 4}), 100, {"0/1": stats(100, dropped=10)}, imp)
    assert r.lost == 2 and not r.ok(1.0)
    assert "lost 2 (unexpected; 10 dropped" in r.report()
    assert "including those lost on purpose" in r.report()
    # A message that never reached the proxy (in 99) is unexpected too.
    r = run(observe(100, lost=dropped | {5}), 100, {"0/1": stats(99, dropped=10)}, imp)
    assert r.lost == 1 and not r.ok(1.0)


def test_duplicates_must_match_the_proxy_copies():
    imp = parse_impairments(duplicate="0.05")
    copies = {1, 2, 3, 4, 5}
    r = run(observe(100, copies=copies), 100, {"0/1": stats(100, dup=5)}, imp)
    assert r.duplicates == 5 and r.proxy_duplicated == 5 and r.missing_copies == 0
    assert r.ok(1.0) and r.measured == 100          # a copy is not measured twice
    assert ("duplication: configured 5.00 %, proxy duplicated 5 of 100 (5.00 %), receiver "
            "got 5 extra copies (0 missing)") in r.report()
    r = run(observe(100, copies=copies - {5}), 100, {"0/1": stats(100, dup=5)}, imp)
    assert r.missing_copies == 1 and r.lost == 0 and not r.ok(1.0)
    # A copy nobody made is wrong as well.
    r = run(observe(100, copies={9}), 100, {"0/1": stats(100)})
    assert r.missing_copies == -1 and not r.ok(1.0)
    assert "receiver got 1 extra copies (-1 missing)" in r.report()


def test_with_jitter_the_error_is_the_proxys_own():
    imp = parse_impairments(jitter='{"dist": "normal", "scale": 0.002}')
    e1 = {"count": 60, "mean_ns": 100_000.0, "min_ns": 0, "max_ns": 900_000,
          "p50_ns": 80_000.0, "p99_ns": 700_000.0}
    e2 = {"count": 40, "mean_ns": 200_000.0, "min_ns": 0, "max_ns": 400_000,
          "p50_ns": 150_000.0, "p99_ns": 300_000.0}
    proxy = {"0/2": stats(60, error=e1), "1/2": stats(40, error=e2, link="obs/1/2")}
    # The receiver's arrivals are far from the jitter-free target: not what is reported.
    r = run(observe(100, late_ns=50 * MS), 100, proxy, imp)
    assert r.error_source == "proxy" and r.measured == 100
    assert r.p50_ms == pytest.approx(0.15) and r.p99_ms == pytest.approx(0.7)
    assert r.max_ms == pytest.approx(0.9) and r.mean_ms == pytest.approx(0.14)
    assert r.min_ms == 0.0
    assert r.ok(1.0) and not r.ok(0.5)
    assert "release error (proxy publish - per-message target with jitter, from the proxy's " \
           "stats; worst link's p50/p99" in r.report()
    # No release recorded by the proxies: nothing measured, not ok.
    r = run(observe(10), 10, {"0/1": stats(10)}, imp)
    assert r.measured == 0 and not r.ok(1e9)


def test_fifo_target_is_the_running_maximum():
    fall = Sinusoid(offset=0.3, amp=0.25, omega=20.0)     # falls at up to 5 s/s
    imp = parse_impairments(ordering="fifo")
    arr = observe(60, profile=fall, fifo=True, late_ns=100_000)
    r = run(arr, 60, {"0/1": stats(60)}, imp, profile=fall)
    assert r.p50_ms == pytest.approx(0.1) and r.p99_ms == pytest.approx(0.1)
    assert "against the jitter-free fifo target" in r.report()
    # Against the exact target the same arrivals would look late.
    r = run(arr, 60, {"0/1": stats(60)}, profile=fall)
    assert r.max_ms > 10.0
    # Arrivals before their target (a scheduler that ignores the delay) show as a negative min.
    early = observe(20, profile=Constant(0.0), late_ns=0)
    r = run(early, 20, {"0/1": stats(20)}, profile=Constant(0.05))
    assert r.min_ms == pytest.approx(-50.0) and r.max_ms == pytest.approx(-50.0)


def test_generated_scenario_carries_the_impairments():
    imp = parse_impairments(jitter='{"dist": "pareto", "scale": 0.001, "shape": 2.5}',
                            loss='{"model": "gilbert", "p_gb": 0.01, "p_bg": 0.3}',
                            duplicate="0.02", ordering="fifo")
    cfg = parse_config(tomllib.loads(scenario_toml(3, Constant(0.05), 100.0, 5.0,
                                                    imp.to_table())))
    assert len(cfg.links) == 3
    for link in cfg.links:
        assert link.jitter == JitterSpec("pareto", 0.001, 2.5)
        assert link.loss == LossSpec("gilbert", p_gb=0.01, p_bg=0.3)
        assert link.duplicate == 0.02 and link.ordering == "fifo"
    assert len({l.seed for l in cfg.links}) == 3
    assert Impairments().to_table() == {} and Impairments().describe() == "none"


@pytest.mark.parametrize("kw, msg", [
    ({"loss": '{"model": "bernoulli", "p": 1.5}'},
     "--loss.p: must be a probability in [0, 1], got 1.5"),
    ({"loss": "0.1"}, '--loss: expected a JSON table such as {"model": "bernoulli", "p": 0.1}, '
                      "got '0.1'"),
    ({"loss": "{bad"}, "--loss: not JSON: "),
    ({"jitter": '{"dist": "pareto", "scale": 0.1}'}, "--jitter.shape: required"),
    ({"jitter": '{"dist": "normal", "scale": 0.1, "colour": 1}'},
     "--jitter.colour: unknown key (allowed: dist, scale, cap)"),
    ({"duplicate": "often"}, "--duplicate: must be a finite number, got 'often'"),
    ({"duplicate": "2"}, "--duplicate: must be a probability in [0, 1], got 2.0"),
    ({"ordering": "lifo"}, "--ordering: must be one of exact, fifo, got 'lifo'"),
])
def test_bad_impairment_options_name_the_option(kw, msg):
    with pytest.raises(ConfigError) as ei:
        parse_impairments(**kw)
    assert str(ei.value).startswith(msg) and "\n" not in str(ei.value)


def test_direct_refuses_impairments():
    with pytest.raises(ConfigError, match=r"^--loss: impairs the proxy's links; not with "
                                          r"--direct$"):
        StressConfig.from_options(direct=True, loss={"model": "bernoulli", "p": 0.1})
    # given at its default value on the command line: still refused
    with pytest.raises(ConfigError, match=r"^--ordering: impairs the proxy's links"):
        StressConfig.from_options(direct=True, ordering="exact")
    with pytest.raises(ConfigError, match=r"^--duplicate: impairs the proxy's links"):
        StressConfig(direct=True, impairments=parse_impairments(duplicate=0.1))
    assert StressConfig.from_options(direct=True).impairments == Impairments()


@pytest.mark.parametrize("kw, msg", [
    ({"links": 0}, "--links: must be >= 1, got 0"),
    ({"links": 2.5}, "--links: must be >= 1, got 2.5"),
    ({"rate": 0.0}, "--rate: must be > 0, got 0.0"),
    ({"rate": math.nan}, "--rate: must be > 0, got nan"),
    ({"duration": -1.0}, "--duration: must be > 0, got -1.0"),
    ({"shards": 0}, "--shards: must be >= 1, got 0"),
    ({"payload": 0}, f"--payload: must be in 1..{wire.MAX_PAYLOAD}, got 0"),
    ({"payload": wire.MAX_PAYLOAD + 1}, f"--payload: must be in 1..{wire.MAX_PAYLOAD}"),
    ({"ready_timeout": 0}, "ready_timeout: must be > 0 seconds, got 0"),
    ({"port": 70000}, "--port: must be in 1..65535, got 70000"),
    ({"rt_priority": 100}, "--rt-priority: must be 0 (off) .. 99, got 100"),
    ({"nice": 20}, "--nice: must be in -20..19, got 20"),
    ({"spin_us": -1.0}, "--spin-us: must be in 0..100000, got -1.0"),
    ({"receive": "poll"}, "--receive: must be one of channel, callback, got 'poll'"),
    ({"profile": "square:1"}, "--profile: expected constant:V"),
    ({"impairments": {"loss": 0.1}}, "impairments: expected an Impairments, got dict"),
])
def test_bad_config_names_the_option(kw, msg):
    with pytest.raises(ConfigError) as ei:
        StressConfig(**kw)
    assert str(ei.value).startswith(msg) and "\n" not in str(ei.value)


def test_config_parses_the_profile_and_derives_the_message_size():
    cfg = StressConfig(profile="constant:0.02", payload=100,
                       impairments=parse_impairments(jitter='{"dist": "uniform", "scale": 0.01}'))
    assert cfg.profile == Constant(0.02)
    assert cfg.n_floats == 6 and cfg.payload_bytes == len(wire.pack("stress", "obs", 0, 0, 0,
                                                                     [0.5] * 6))
    assert cfg.max_delay == pytest.approx(0.02 + cfg.impairments.jitter.bound())
    with pytest.raises(AttributeError):
        cfg.links = 3                                   # frozen


def test_report_shows_the_proxys_own_share_of_the_error_and_the_steal():
    def err(p50_ms, p99_ms):
        return {"count": 50, "mean_ns": p50_ms * MS, "min_ns": 0, "max_ns": 2 * p99_ms * MS,
                "p50_ns": p50_ms * MS, "p99_ns": p99_ms * MS}

    a = stats(100, error=err(0.05, 0.2), link="obs/0/1")
    b = stats(100, error=err(0.08, 0.1), link="obs/1/2")
    r = run(observe(100), 100, {"0/1": {"links": {**a["links"], **b["links"]}}}, steal=0.125)
    assert r.proxy_release_error() == (pytest.approx(0.08), pytest.approx(0.2))
    rep = r.report()
    assert "of which the proxy's own timing" in rep and "p50 0.080 ms, p99 0.200 ms" in rep
    assert "CPU stolen by the hypervisor while traffic ran: 12.5 %" in rep
    # No error samples in the proxies' stats, no steal reading: neither line.
    rep = run(observe(100), 100, {"0/1": stats(100)}).report()
    assert "own timing" not in rep and "stolen" not in rep


def test_report_says_when_a_proxys_final_stats_are_missing():
    r = run(observe(100), 100, {"0/1": stats(100)})
    assert r.stats_final and "final stats did not arrive" not in r.report()
    r = run(observe(100), 100, {"0/1": stats(100, final=False)})
    assert not r.stats_final
    assert "a proxy's final stats did not arrive" in r.report()
