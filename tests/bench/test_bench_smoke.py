"""Smoke runs of every bench in bench/: each one for real, at its smallest size (a few
seconds, small sizes, its own options), checked for the figures it promises: its printed
table or lines, or its JSON with the expected keys and finite numbers.  The figures
themselves are not judged (they depend on the host's load); only that they are there and
make sense (percentiles in order, counts that match what was sent).

Tests marked ``multiprocess`` start processes of their own (agents, routers, the cluster)
or Zenoh sessions; ``slow`` ones take more than a few seconds.
"""

from __future__ import annotations

import json
import re
import sys

import pytest

from smoke_lib import (BENCH, BIN, PY, REPO, finite, free_port, last_json, line_with, numbers,
                       run_tool)

sys.path.insert(0, str(BENCH))

SCENARIO = REPO / "deploy" / "scenarios" / "paper_a.toml"
AGENTS = (0, 1, 2, 3, 4)          # paper_a: the leader and four followers


def _ok(r) -> str:
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    return r.stdout


# ---------------------------------------------------------------- in-process benches


def test_bench_clock_offset_prints_every_scenario():
    from scenario import load_scenario

    out = _ok(run_tool([PY, BENCH / "bench_clock_offset.py"], 120))
    lines = out.splitlines()
    assert lines[0].startswith("offset -> worst |(e^{A0 d} - I) x0(t)|")
    assert lines[1].split()[:2] == ["scenario", "d=0.001"] and "d(1e-2)" in lines[1]
    names = sorted(load_scenario(p).name for p in (REPO / "deploy" / "scenarios").glob("*.toml"))
    rows = {ln.split()[0]: numbers(ln.split(None, 1)[1]) for ln in lines[2:]}
    assert sorted(rows) == names
    for name, v in rows.items():
        errs, tol3, tol2 = v[:4], v[4], v[5]
        assert len(v) == 6 and finite(*errs) and min(errs) >= 0, (name, v)
        assert errs == sorted(errs), (name, v)      # a larger offset, a larger error
        assert 0 < tol3 <= tol2, (name, v)          # inf: the leader's state decays


def test_bench_checkpoint_times_every_step(tmp_path):
    d = tmp_path / "ck"
    out = _ok(run_tool([PY, BENCH / "bench_checkpoint.py", "--writes", "5", "--dir", d], 120))
    head = line_with(out, "checkpoint of agent 3 (")
    assert head.endswith(" bytes") and numbers(head)[-1] > 0
    for prefix in ("on the tick (counters + submit, a copy):", "encode (msgpack + sha256):",
                   "decode and check (at a restart):"):
        (us,) = numbers(line_with(out, prefix).split(":", 1)[1])
        assert finite(us) and us > 0, prefix
    assert f"encode + atomic write with fsync (5, {d}):" in out
    p50, p99, mx = numbers(line_with(out, "p50 "))
    assert finite(p50, p99, mx) and 0 < p50 <= p99 <= mx
    assert any(d.iterdir()), "--dir is kept, with the checkpoints written there"


@pytest.mark.slow
def test_bench_netem_scheduler_only():
    out = _ok(run_tool([PY, BENCH / "bench_netem.py", "--scheduler-only"], 180))
    sched = line_with(out, "[scheduler] paper run, 400k messages")
    assert "us/msg CPU" in sched and "(best of 3)" in sched
    wall, cpu = numbers(sched.split(":", 1)[1])[:2]
    assert finite(wall, cpu) and wall > 0 and cpu > 0
    exact, fifo = line_with(out, "[2->4 exact]"), line_with(out, "[2->4 fifo]")
    # exact ordering: no delay beyond tau, samples overtaken; fifo: the reverse
    assert "mean 0.000 s, max 0.000 s" in exact and not exact.endswith("reordered 0")
    assert fifo.endswith("reordered 0") and numbers(fifo.split("mean", 1)[1])[0] > 0
    late = numbers(line_with(out, "[oversleep] Event.wait(0.7 ms) x 2000").split("late by:")[1])
    assert len(late) == 5 and finite(*late) and late == sorted(late)


def test_reproduce_runs_one_step_into_a_docs_directory(tmp_path):
    r = run_tool([PY, BENCH / "reproduce.py", "--quick", "--only", "bounds", "--docs", tmp_path],
                 180, cwd=tmp_path)
    out = _ok(r)
    assert "largest certified tau_bar (Algorithm 1)" in out
    data = json.loads((tmp_path / "figures" / "reproduction.partial.json").read_text())
    assert data["quick"] is True and finite(data["timings"]["step_bounds"])
    assert sorted(data["certified_tau_bar"]) == ["1", "2", "3", "4"]
    for i, b in data["certified_tau_bar"].items():
        assert finite(b["tau_bar"], b["upper"]) and 0 < b["tau_bar"] < b["upper"], (i, b)
        assert b["evaluations"] > 0
    # one search per plant type: agent 4 has agent 1's plant, and its result
    assert data["certified_tau_bar"]["4"] == data["certified_tau_bar"]["1"]
    for i in ("1", "2", "3"):
        assert f"agent {i}: certified up to" in out
    # a partial run leaves the document (and the full run's data) alone
    assert not (tmp_path / "reproduction.md").exists()
    assert not (tmp_path / "figures" / "reproduction.json").exists()


@pytest.mark.slow
def test_bench_simulate_quick_json_and_doc(tmp_path):
    js, doc = tmp_path / "sim.json", tmp_path / "sim.md"
    doc.write_text("# simulation\n")
    out = _ok(run_tool([PY, BENCH / "bench_simulate.py", "--quick", "--repeat", "1", "--json",
                        js, "--doc", doc], 240))
    assert line_with(out, "paper run: 100 s at 200 Hz ticks / 100 Hz messages:")
    assert "scaling (40 s at the default rates):" in out
    r = json.loads(js.read_text())
    p = r["paper_run"]
    assert p["duration"] == 100.0 and finite(p["loop_s"], p["total_s"], p["cpu_s"])
    assert 0 < p["loop_s"] <= p["total_s"] and p["agent_steps_per_s"] > 0
    b = r["breakdown"]
    assert finite(b["wall_s"], b["model_s"], b["scheduler_s"], b["driver_s"])
    assert 0 < b["model_s"] < b["wall_s"] and sorted(b["model_s_per_agent"]) == list("01234")
    assert sorted(r["hot_path_us"]) == list("01234")
    for v in r["hot_path_us"].values():
        assert finite(v["publish_tick_us"], v["quiet_tick_us"]) and v["publish_tick_us"] > 0
    assert [s["followers"] for s in r["scaling"]] == [4, 8, 16]
    for s in r["scaling"]:
        assert finite(s["wall_s"], s["cpu_s"], s["cpu_us_per_agent_tick"]) and s["wall_s"] > 0
        assert f"{s['followers']:3d} followers, {s['links']:3d} links:" in out
    text = doc.read_text()
    assert text.startswith("# simulation\n") and "<!-- BEGIN bench -->" in text
    assert "| 16 | 39 |" in text and "<!-- END bench -->" in text
    assert (tmp_path / "figures" / "bench_scaling.png").read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------- processes of their own


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.slow
def test_bench_experiment_prints_both_times_and_identical_tables():
    out = _ok(run_tool([PY, BENCH / "bench_experiment.py", "--points", "2", "--duration", "20",
                        "--workers", "2", "--repeat", "1"], 240))
    r = last_json(out)
    assert r["points"] == 2 and r["workers"] == 2 and r["identical"] is True
    assert finite(r["wall_1"], r["wall_n"], r["cpu_1"], r["cpu_n"], r["speedup"])
    assert r["wall_1"] > 0 and r["wall_n"] > 0 and r["cpu_1"] > 0
    assert line_with(out, "speed-up:").endswith("tables identical: True")


@pytest.mark.slow
def test_run_experiments_runs_the_loss_map_and_writes_the_doc(tmp_path):
    doc = tmp_path / "experiments.md"
    doc.write_text("# x\n\n<!-- results: begin -->\nold\n<!-- results: end -->\ntail\n")
    _ok(run_tool([PY, BENCH / "run_experiments.py", "--only", "paper_a_loss_map", "--out",
                  tmp_path / "exp", "--doc", doc, "--figures", tmp_path / "fig"], 600))
    text = doc.read_text()
    assert "old" not in text and text.endswith("<!-- results: end -->\ntail\n")
    assert "![Loss against delay amplitude](figures/experiments/paper_a_loss_map.png)" in text
    assert (tmp_path / "fig" / "paper_a_loss_map.png").stat().st_size > 10_000
    rows = (tmp_path / "exp" / "paper_a_loss_map" / "simulate" / "runs.csv").read_text()
    assert rows.count("\n") == 1 + 36 * 4                  # 6 x 6 points, 4 followers
    assert "| 1 | 0.9 |" in text or "| 1 | not certified |" in text   # margins: not run
    assert "not run" in text and "no live spot-checks run" in text


def test_bench_design_small(tmp_path):
    out = _ok(run_tool([PY, BENCH / "bench_design.py", "--repeat", "1", "--skip-bound",
                        "--followers", "12"], 240, cwd=tmp_path))
    for mod in ("design.cli", "design.api", "design.lmi", "clarabel", "cvxpy"):
        (t,) = numbers(line_with(out, f"import {mod} ").split(None, 2)[2])
        assert finite(t) and t >= 0, mod
    for plant in ("agents 1,4 (3x1)", "agent 2 (4x2)", "agent 3 (6x2)"):
        row = line_with(out, plant)
        assert row.endswith("CERTIFIED") and len(numbers(row.split(")", 1)[1])) == 2, row
    assert "exit 0" in line_with(out, "wall: best") and "4. design bound" not in out
    assert line_with(out, "5. 12 followers of 10 plant types")
    assert "12 followers, 10 plant types, 10 LMI solves" in out and "all certified: True" in out
    assert "exit 0, file" in line_with(out, "design gains (subprocess):")


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_agentd_runs_the_daemons_and_writes_its_json(tmp_path):
    js = tmp_path / "agentd.json"
    out = _ok(run_tool([PY, BENCH / "bench_agentd.py", "--seconds", "3", "--start-delay", "1",
                        "--json", js], 240))
    for head in ("model step (us per tick, in-process): agent 0",
                 "agent's own work, transport excluded (fraction of a core): agent 0",
                 "daemons at the defaults (200 Hz, 100 Hz publication, time scale 1), 3 s",
                 "the same with Rerun logging (each agent saving an .rrd):"):
        assert head in out, head
    r = json.loads(js.read_text())
    assert {"model_us_per_tick", "agent_work_fraction", "no_rerun", "rerun", "steal_fraction",
            "load_before", "load_after"} <= set(r)
    for key in ("model_us_per_tick", "agent_work_fraction"):
        assert sorted(r[key]) == list("01234") and all(finite(v) and v > 0
                                                        for v in r[key].values()), key
    assert finite(r["steal_fraction"])
    for run in ("no_rerun", "rerun"):
        assert sorted(r[run]) == list("01234"), run
        for i, a in r[run].items():
            lat = a["lateness_ms"]
            assert finite(lat["p50"], lat["p99"], lat["max"]) and lat["p50"] <= lat["p99"] <= lat["max"]
            assert a["ticks"] >= 550 and 0 <= a["overruns"] <= a["ticks"], (run, i, a)
            assert finite(a["cpu_self"], a["cpu_proc"], a["rss_mb"]) and a["rss_mb"] > 0
            assert (a["rerun"] is None) == (run == "no_rerun"), (run, i)
    for i, a in r["rerun"].items():
        assert a["rerun"]["records"] > a["rerun"]["dropped"] >= 0, (i, a["rerun"])
        assert finite(a["rerun"]["loop_us_per_publish_tick"], a["rerun"]["thread_us_per_record"])


@pytest.mark.multiprocess
def test_bench_shutdown_two_cycles():
    out = _ok(run_tool([PY, BENCH / "bench_shutdown.py", "--cycles", "2"], 120))
    line = line_with(out, "2 of 2 cycles exited cleanly on SIGTERM; exit time median")
    med, mx = numbers(line.split("median")[1])
    assert finite(med, mx) and 0 < med <= mx < 20000


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_reconnect_one_run_per_setting():
    out = _ok(run_tool([PY, BENCH / "bench_reconnect.py", "--runs", "1"], 150))
    for name in ("Zenoh default", "CONNECT_RETRY"):
        line = line_with(out, name)
        assert line.endswith(" s after the restart"), line
        (resumed,) = numbers(line.split("delivery resumed")[1])
        # the router was down for 0.5 s: something was lost, and delivery resumed in the
        # 6 s watched after its restart
        assert finite(resumed) and -1.0 < resumed < 6.0, line


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_zenoh_cpu_two_rates():
    out = _ok(run_tool([PY, BENCH / "bench_zenoh_cpu.py", "--rates", "0,200", "--seconds", "1"],
                       150))
    quiet, fed = line_with(out, "[receive 0/s]"), line_with(out, "[receive 200/s]")
    for line in (quiet, fed):
        assert "200 Hz loop + 300 msg/s published" in line and "% of a core" in line
    got0 = numbers(quiet.split("published,")[1])[0]
    got = numbers(fed.split("published,")[1])[0]
    assert got0 == 0 and 100 <= got <= 260, (quiet, fed)   # the window's messages only
    fit = line_with(out, "[fit] CPU = ")
    assert fit.endswith("us per received message") and finite(*numbers(fit))
    for i in AGENTS:
        floor = line_with(out, f"[floor] agent {i}: receives")
        assert floor.endswith("(target 3 %)") and finite(*numbers(floor)), floor


@pytest.mark.multiprocess
@pytest.mark.slow
def test_floor_cluster_prints_its_json():
    r = run_tool([PY, BENCH / "floor_cluster.py", SCENARIO, "--seconds", "1", "--warmup", "0.5"],
                 150)
    res = last_json(_ok(r))
    roles = {"netem", "monitor", *(f"agent{i}" for i in AGENTS)}
    assert set(res["cpu"]) == roles and all(finite(v) and v >= 0 for v in res["cpu"].values())
    assert finite(res["total"], res["steal"], res["window_s"]) and res["total"] > 0
    fl = res["delivery_floor"]
    assert fl["count"] > 0 and finite(fl["p50_ms"], fl["p99_ms"], fl["max_ms"])
    assert 0 <= fl["p50_ms"] <= fl["p99_ms"] <= fl["max_ms"]
    late = res["lateness_floor"]
    assert late["count"] > 0 and finite(late["p50_ms"], late["p99_ms"], late["max_ms"])
    assert 0 <= late["p50_ms"] <= late["p99_ms"] <= late["max_ms"]
    got = res["received"]
    assert got["forwarder"] > 0 and got["monitor"] > 0
    assert all(got[f"agent{i}"] > 0 for i in AGENTS[1:])   # the followers' bundles
    assert got["agent0"] == 0                              # the leader receives nothing


@pytest.mark.multiprocess
def test_rogue_publisher_floods_every_key_and_a_refused_session_is_one_line(tmp_path):
    import subprocess
    import time

    from scenario import load_scenario
    from mascore import wire
    from mascore.bus import open_bus

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([str(BIN / "agentd"), "router", "--listen", ep],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert router.stdout.readline(), "the router did not start"
        run = "rogue-smoke"
        seen: dict[str, int] = {}
        forged = []

        def on(key: str, payload: bytes) -> None:
            seen[key] = seen.get(key, 0) + 1
            if key == wire.raw_key(run, "obs", 1):
                try:
                    forged.append(wire.decode(payload, run=run))
                except wire.WireError:
                    pass

        with open_bus([ep]) as bus:
            bus.subscribe(wire.run_expr(run), on)
            time.sleep(0.5)
            r = run_tool([PY, BENCH / "rogue_publisher.py", SCENARIO, "--run-id", run,
                          "--connect", ep, "--rate", "500", "--duration", "1",
                          "--epoch-ns", str(time.time_ns()), "--forge-as", "1"], 60)
            time.sleep(0.3)
        res = last_json(_ok(r))
    finally:
        router.terminate()
        router.wait(timeout=10)
        router.stdout.close()
    scn = load_scenario(SCENARIO)
    n = 1 + len(scn.ids)
    assert res["keys"] == 2 * n + len(scn.links) + n and res["identity"] is None
    assert 250 <= res["sent"] <= 520 and finite(res["wall_s"], res["rate"], res["cpu_percent"])
    # the garbage went round every key; the forged samples decode as agent 1's own
    assert sum(1 for k in seen if "/link/" in k) == len(scn.links) + n, sorted(seen)
    assert sum(seen.values()) >= 0.8 * res["sent"], (sum(seen.values()), res)
    # (garbage that decodes, e.g. agent 0's sample on agent 1's key, has small seq numbers)
    forged = [e for e in forged if e.seq >= 10 ** 9]
    assert forged and all(e.src == 1 and e.kind == "obs" and e.x == (5.0, 5.0) for e in forged)
    assert [e.seq for e in forged] == sorted(e.seq for e in forged)
    r = run_tool([PY, BENCH / "rogue_publisher.py", SCENARIO, "--run-id", run, "--connect", ep,
                  "--tls-dir", tmp_path / "none", "--identity", "rogue", "--duration", "1"], 60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("rogue: ")


# ---------------------------------------------------------------- the whole cluster


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_footprint_cluster_table_and_json():
    ports = ["--router-port", str(free_port()), "--grpc-port", str(free_port()),
             "--web-port", str(free_port())]
    r = run_tool([PY, BENCH / "bench_footprint.py", "--seconds", "1.5", "--warmup", "1",
                  "--no-floor", "--", *ports], 300)
    out = r.stdout
    assert r.returncode in (0, 1), (r.stdout + r.stderr)[-4000:]   # 1: a budget missed
    assert line_with(out, "footprint: paper_a.toml, 1.5 s window after 1 s, steal")
    assert line_with(out, "process").split() == ["process", "cluster", "%", "floor", "%"]
    for role in ("netem", "monitor", *(f"agent{i}" for i in AGENTS)):
        (cpu,) = numbers(line_with(out, f"{role} ").split(None, 1)[1])
        assert finite(cpu) and cpu >= 0, role
    verdicts = [ln.strip() for ln in out.splitlines() if ln.strip().startswith(("met:", "MISSED:"))]
    assert len(verdicts) == 4 and (r.returncode == 0) == all(v.startswith("met:") for v in verdicts)
    res = last_json(out)
    c, d = res["cluster"], res["delays"]
    assert res["floor"] is None and c["secure"] is True
    assert finite(c["total"], c["lateness_p99_ms"]) and c["total"] > 0 and c["ticks"] > 0
    assert d["count"] > 0 and d["early"] == 0 and d["wrong"] == 0 and d["undecodable"] == 0
    assert finite(d["p50_ms"], d["p99_ms"], d["max_ms"]) and d["p50_ms"] <= d["p99_ms"] <= d["max_ms"]
    assert f"release error at the receiver ({d['count']} messages)" in out


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_scale_one_small_size(tmp_path):
    import benchlib_scale

    png = tmp_path / "scale.png"
    r = run_tool([PY, BENCH / "bench_scale.py", "--sizes", "2", "--seconds", "1.5", "--warmup",
                  "1", "--duration", "6", "--plot", png, "--json", "--floor-seconds", "1",
                  "--publication", "staggered"], 300)
    out = _ok(r)
    res = json.loads(out.strip().splitlines()[-1])
    assert res["conditions"]["sizes"] == [2] and res["budgets"] == benchlib_scale.BUDGETS
    (row,) = res["sizes"]
    # the bench measures cost, not the verdict of its 6 s run; what it reports of that
    # verdict must be the run's own: exit 0 exactly when the run matched
    assert row["N"] == 2 and row["secure"] is True and row["run_rc"] in (0, 3, 4)
    assert (row["run_rc"] == 0) == bool(row["match"]), row
    assert finite(row["total"], row["lateness_p99_ms"], row["overrun_pct"], row["live_vs_sim"],
                  row["msgs"]["total"], row["release"]["p99_ms"], row["rss_max"])
    assert row["total"] > 0 and row["ticks"] > 0 and row["release"]["count"] > 0
    fl = row["floor"]
    assert finite(fl["total"], fl["lateness_p99_ms"], fl["release_p99_ms"]) and fl["total"] > 0
    assert res["conditions"]["publication"] == "staggered"
    assert {"agent0", "agent1", "agent2", "netem", "monitor"} <= set(row["cpu"])
    table = r.stderr
    assert all(col in table for col in benchlib_scale.COLUMNS), table
    assert any(ln.split()[:2] == ["2", str(row["edges"])] for ln in table.splitlines())
    assert "largest N within every budget:" in table
    assert (res["largest_within_budgets"] == 2) == (res["next_misses"] == [])
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.netns
@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_hosts_one_and_two_hosts(tmp_path):
    """bench_hosts on 1 and 2 namespace hosts (root, as CI): the per-host CPU sums to the
    total, the two-host run has a router and a netem shard per host, nothing is left."""
    import os
    import subprocess as sp

    if os.geteuid() != 0:
        pytest.fail("network namespaces need root (CI runs as root)")
    r = run_tool([PY, BENCH / "bench_hosts.py", "--followers", "3", "--hosts", "1,2",
                  "--seconds", "1.5", "--warmup", "1", "--duration", "6", "--floor-seconds",
                  "1", "--json"], 600)
    out = _ok(r)
    res = json.loads(out.strip().splitlines()[-1])
    assert res["failed"] is None and res["conditions"]["hosts"] == [1, 2]
    one, two = res["rows"]
    for row, h in ((one, 1), (two, 2)):
        assert row["hosts"] == h and row["shards"] == h and len(row["per_host"]) == h
        assert row["run_rc"] in (0, 3, 4) and (row["run_rc"] == 0) == bool(row["match"]), row
        assert finite(row["total"], row["lateness_p99_ms"], row["release_p99_ms"],
                      row["live_vs_sim"]) and row["total"] > 0
        assert abs(sum(row["per_host"]) - row["total"]) < 1e-6 * max(1.0, row["total"])
        assert all(v > 0 for v in row["per_host"]), row["per_host"]
        assert {"router", "netem", "agent", "monitor"} <= set(row["by_kind"]), row["by_kind"]
    assert finite(res["floor"]["total"]) and res["floor"]["total"] > 0
    assert "per host %" in r.stderr and "floor (bench/floor_cluster.py" in r.stderr
    left = sp.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not re.search(r"^bh[0-9]+x[0-9]+-", left, re.M), left


def test_every_shipped_bench_has_a_smoke_run():
    """A bench added to bench/ without a smoke run here fails this (helpers excepted)."""
    here = (REPO / "tests" / "bench").glob("test_*.py")
    text = "".join(p.read_text() for p in here)
    tools = sorted(p.name for p in BENCH.glob("*.py") if not p.name.startswith("benchlib_"))
    assert tools and [t for t in tools if f'"{t}"' not in text] == []


@pytest.mark.multiprocess
@pytest.mark.slow
def test_bench_launch_prints_its_table():
    out = _ok(run_tool([PY, BENCH / "bench_launch.py", "--runs", "1", "--", "--insecure"], 300))
    rows = [ln for ln in out.splitlines() if ln.startswith("| this checkout |")]
    assert len(rows) == 1, out
    e_med, e_max, b_med, b_max = numbers(rows[0])
    assert 0 < e_med <= e_max < 120 and 0 < b_med <= b_max < 120


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.browser
def test_bench_viewer_prints_the_lag_table(tmp_path):
    """A 40 s run at time scale 4 with the web viewer open: the table's rows and the JSON."""
    out = _ok(run_tool([PY, BENCH / "bench_viewer.py", "--time-scale", "4", "--duration", "40",
                        "--json", tmp_path / "lag.json", "--", "--insecure"], 400))
    rows = [ln for ln in out.splitlines() if ln.startswith("| ")]
    assert rows[0].startswith("| part of the run") and rows[-1].startswith("| whole run |"), out
    res = json.loads((tmp_path / "lag.json").read_text())
    assert res["rc"] == 0 and res["samples"], res.get("rc")
    assert res["recording_bytes"] > 0 and res["browser_cpu"] > 0
    w = res["whole"]
    run = [r for r in res["samples"] if r["now"] >= 0]     # from the epoch on
    assert w["samples"] == len(run) > 0
    lags = [r["lag"] for r in run if r["lag"] is not None]
    assert w["with_data"] == len(lags)
    if lags:                  # the viewer may still be loading when a 10 s run ends
        assert w["lag_p50"] <= w["lag_p90"] <= w["lag_max"] == max(lags)

