"""``netem stress`` live, tiny: the floor alone (``--direct``), two proxy shards, and the
ceiling search (``--ceiling``), each a second of traffic on loopback, checked for the
report and the JSON it promises.  (deploy/stress_netem.sh's own runs, and the ratio
target, are tests/deploy/test_stress_netem.py.)"""

from __future__ import annotations

import re

import pytest

from smoke_lib import BIN, finite, free_port, last_json, line_with, numbers, run_tool

pytestmark = pytest.mark.multiprocess

NETEM = BIN / "netem"
TINY = ["--duration", "1", "--warmup", "0.2", "--json"]


def _ordered(res: dict) -> bool:
    return (finite(res["p50_ms"], res["p99_ms"], res["max_ms"])
            and 0 <= res["p50_ms"] <= res["p99_ms"] <= res["max_ms"])


@pytest.mark.slow      # 5-7 s
def test_stress_direct_is_the_floor_alone():
    port = free_port()
    # a loose budget: the host's load is not what is checked here
    r = run_tool([NETEM, "stress", "--direct", "--links", "2", "--rate", "200", "--port", port,
                  "--budget-p99-ms", "1000", *TINY], 120)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert line_with(out, "stress: 2 links, 200 msg/s total, 1 s").endswith(
        "direct Zenoh pub/sub (no proxy)")
    assert "path: publisher -> router -> receiver (2 Zenoh hops)" in out
    assert out.splitlines()[-1] == "budget p99 <= 1000 ms, no unexpected loss: within ok"
    res = last_json(out)
    assert res["direct"] is True and res["topology"] == "direct" and res["shards"] == 0
    assert res["sent"] == res["received"] == 200 and res["lost"] == 0 and res["duplicates"] == 0
    assert _ordered(res) and res["measured"] > 0 and finite(res["throughput"], res["steal"])
    assert res["proxy_in"] == 0                                   # no proxy on the path


@pytest.mark.slow      # 5-7 s
def test_stress_two_shards_beside_the_floor():
    r = run_tool([NETEM, "stress", "--shards", "2", "--links", "4", "--rate", "400",
                  "--budget-p99-ms", "1000", *TINY], 150)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "stress: 4 links, 400 msg/s total, 1 s, 91 B payload, 2 shard(s)" in out
    assert "path: publisher -> router -> 2 proxies -> router -> receiver (4 Zenoh hops)" in out
    ins = []
    for shard in ("0/2", "1/2"):
        line = line_with(out, f"proxy {shard}: in ")
        ins.append(numbers(line.split(":", 1)[1])[0])
        assert "dropped_loss 0" in line and "malformed 0" in line, line
    assert sum(ins) == 400 and min(ins) > 0          # split by receiver, every message once
    ratio = re.search(r"p50 (\S+)x, p99 (\S+)x$", line_with(out, "ratio proxy / floor"))
    assert ratio and finite(*map(float, ratio.groups()))
    res = last_json(out)
    assert res["shards"] == 2 and res["hops"] == 4 and res["topology"] != "direct"
    assert res["sent"] == res["received"] == 400 and res["lost"] == 0 and _ordered(res)
    assert res["proxy_in"] == 400 and len(res["rss_peak_kb"]) == 2
    fl = res["floor"]
    assert fl["direct"] is True and fl["sent"] == fl["received"] == 400 and _ordered(fl)
    assert finite(res["ratio_p99"]) and res["ratio_p99"] > 0


@pytest.mark.slow      # 5-7 s
def test_stress_ceiling_search_reports_its_steps():
    # A p99 criterion no run can meet: the search stops after its first rate, which keeps
    # it to one run (of the proxy and its floor) while going through the whole command.
    r = run_tool([NETEM, "stress", "--ceiling", "--ceiling-from", "300", "--ceiling-p99-ms",
                  "1e-6", "--links", "2", *TINY], 150)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    step = line_with(out, "[ceiling] 300 msg/s: proxy throughput")
    assert "; floor p99 " in step and step.endswith("above 1e-06 ms)") and "NOT sustained" in step
    assert line_with(out, "ceiling, one proxy process: no rate sustained; stopped: at 300 msg/s: "
                          "p99 ")
    res = last_json(out)
    assert res["sustained"] == 0.0 and res["reason"].startswith("at 300 msg/s: p99 ")
    (s,) = res["steps"]
    assert s["rate"] == 300.0 and len(s["failed"]) == 1 and s["failed"][0].startswith("p99 ")
    p, fl = s["proxy"], s["floor"]
    assert p["shards"] == 1 and p["sent"] == p["received"] == 300 and p["lost"] == 0
    assert _ordered(p) and p["p99_ms"] > 1e-6 and finite(p["cpu_share"])
    assert fl["direct"] is True and fl["sent"] == fl["received"] == 300 and _ordered(fl)


def test_stress_refuses_the_ceiling_with_direct_before_running():
    r = run_tool([NETEM, "stress", "--ceiling", "--direct"], 60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "netem: --ceiling: ramps the proxy's rate; not with --direct"
