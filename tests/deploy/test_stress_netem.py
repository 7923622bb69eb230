"""deploy/stress_netem.sh runs `netem stress` in the project's venv, the proxy beside its floor.

Every run here measures the floor in the same invocation (the bare transport
at the same rate, links, payload and duration, the publisher alternating
between the two paths), and is judged against it:

* the short run is gated on what a broken proxy would violate: no unexpected
  loss, no message before its target (a scheduler that ignores the delay
  releases them ``DELAY`` early), and p50 / p99 within a bound that stays below
  one ``DELAY`` above the floor (a scheduler that adds the delay twice, or
  holds messages a period too long, is ``DELAY`` late);
* the ratio run is the issue's target: at 5,000 msg/s on 10 links (or, on a
  host where that would take the proxy past half a core, at the rate that
  gives it half a core, sized from its CPU per message measured first) the
  proxy's p99 at most 1.5 times the floor's p99, and its p50 at most twice the
  floor's.  The host's load comes in bursts (a shared machine's other work),
  so the run is tried up to three times (about 15 s each) and passes when one
  attempt is within both; a proxy that adds latency of its own fails every
  attempt.  Checked by breaking the proxy, then reverting: a release loop
  slowed by 1 ms a batch gave p99 ratios 5.6x, 2.9x, 3.7x; one slowed by
  0.3 ms a batch can pass the p99 ratio (0.97x and 2.0x seen) but not the p50
  ratio (2.9x, 3.0x); a scheduler that adds the delay twice gave 96x-154x (and
  fails the short run).
"""

from __future__ import annotations

import json
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.multiprocess

DELAY_MS = 50.0


def _stress(*args: str, timeout: float = 180) -> tuple[subprocess.CompletedProcess, dict]:
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), *args, "--json"],
                       capture_output=True, text=True, timeout=timeout, cwd=REPO)
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert rows, r.stdout + r.stderr
    return r, json.loads(rows[-1])


def test_stress_script_short_run_beside_its_floor():
    budget_p99 = 0.6 * DELAY_MS         # above the floor's p99 (checked below)
    r, res = _stress("--links", "3", "--rate", "300", "--duration", "1.5", "--warmup", "0.3",
                     "--profile", f"constant:{DELAY_MS / 1000:g}",
                     "--budget-p99-ms", f"{budget_p99:g}")
    out = r.stdout + r.stderr
    floor = res["floor"]
    assert r.returncode == 0, out
    assert "stress: 3 links, 300 msg/s total" in r.stdout and "within ok" in r.stdout
    assert "path: publisher -> proxy (the router) -> receiver (2 Zenoh hops)" in r.stdout
    assert "floor (publisher -> router -> receiver" in r.stdout
    assert floor["direct"] and floor["lost"] == 0 and floor["sent"] == 450, out
    assert floor["min_ms"] >= 0.0, out          # receiver after sender: one host clock
    assert res["topology"] == "proxy-router" and res["hops"] == floor["hops"] == 2
    assert res["sent"] == 450 and res["received"] == res["sent"] and res["lost"] == 0, out
    assert res["duplicates"] == 0 and res["missing_copies"] == 0, out
    assert res["error_source"] == "receiver" and res["measured"] >= 300, out
    # Never before the target (1 ms of tolerance for the proxy's clock reads).
    assert res["min_ms"] >= -1.0, out
    assert res["p50_ms"] <= floor["p50_ms"] + 0.2 * DELAY_MS, out
    assert res["p99_ms"] <= floor["p99_ms"] + 0.6 * DELAY_MS, out
    assert res["ratio_p99"] == pytest.approx(res["p99_ms"] / floor["p99_ms"])


#: The proxy's share of one core the ratio run is sized for: well below saturation, so
#: the run measures the proxy's timing, not a queue behind a saturated core.
SIZED_SHARE = 0.5
#: The issue's rate; a host on which the proxy needs more than 100 us a message gets less.
TARGET_RATE = 5000


def _sized_rate() -> tuple[int, float]:
    """The rate at which the proxy takes SIZED_SHARE of a core on this host, from its CPU
    per message measured in a short run at 1,000 msg/s (an upper bound: the proxy's fixed
    costs are spread over fewer messages), in steps of 500, at most TARGET_RATE."""
    r, res = _stress("--links", "10", "--rate", "1000", "--duration", "2", "--warmup", "0.3",
                     "--no-floor", "--budget-p99-ms", "1000")
    cost = res["cpu_us_per_msg"]
    assert r.returncode == 0 and cost == cost and cost > 0, r.stdout + r.stderr
    return int(min(TARGET_RATE, max(500, (SIZED_SHARE * 1e6 / cost) // 500 * 500))), cost


def test_stress_ratio_to_the_floor_at_a_rate_sized_for_the_host():
    """At 5,000 msg/s on 10 links where the proxy needs at most 100 us a message (a quiet
    host of the CI kind), else at the rate that gives it half a core: the proxy's p99 at
    most 1.5x the floor's and its p50 at most 2x.  On the slower machine of this kind
    (201 us a message) 5,000 msg/s is 101 % of a core: that measured saturation, not the
    proxy's timing, so the rate is sized from the cost measured first, in this run."""
    rate, cost = _sized_rate()
    print(f"proxy CPU {cost:.0f} us a message at 1,000 msg/s: ratio run at {rate} msg/s")
    duration = 4.0
    tries = []
    for _ in range(3):
        r, res = _stress("--links", "10", "--rate", str(rate), "--duration", f"{duration:g}",
                         "--warmup", "0.5", "--budget-p99-ms", "1000", "--budget-ratio", "1.5")
        out = r.stdout + r.stderr
        assert res["lost"] == 0 and res["floor"]["lost"] == 0, out
        assert res["received"] == res["sent"] == int(rate * duration), out
        tries.append((r.returncode, round(res["ratio_p99"], 2), round(res["ratio_p50"], 2),
                      res["p99_ms"], res["floor"]["p99_ms"], res["cpu_share"], res["steal"],
                      res["load"][0]))
        # the proxy was not saturated: the run measured its timing
        assert res["cpu_share"] <= 0.9, (tries, out)
        if r.returncode == 0:
            assert "budget ratio p99 <= 1.5x the floor's: within ok" in r.stdout
            assert res["ratio_p99"] <= 1.5
            # The median is steadier than the tail: a proxy whose release loop is
            # 0.3 ms slow a batch shows a p50 ratio near 3 even when its p99 passes.
            assert res["ratio_p50"] <= 2.0, out
            break
        assert r.returncode == 1, out
        assert "budget ratio p99 <= 1.5x the floor's: BROKEN: the proxy's p99" in r.stdout
    print(f"(exit, p99 ratio, p50 ratio, proxy p99, floor p99, proxy CPU share, steal, load) "
          f"per try: {tries}")
    assert tries[-1][0] == 0, f"per try: {tries}"


def test_stress_script_bad_option_exits_2():
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), "--links", "0"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "netem: --links: must be >= 1, got 0"
    r = subprocess.run([str(REPO / "deploy" / "stress_netem.sh"), "--budget-ratio", "1.5",
                        "--no-floor"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == ("netem: --budget-ratio: needs the floor; "
                                                 "not with --no-floor")
