"""Benchmark of the offline simulation: ``python bench/bench_simulate.py [--quick] [--json FILE]``.

Prints
1. the paper's 400 s run at the daemon's default rates (200 Hz ticks, 100 Hz
   messages, time scale 1): wall seconds (target: <= 10 s), and the same run
   with the model's ``step`` and netem's scheduler timed separately;
2. the model's hot path as the daemon runs it: microseconds per ``step`` call
   of each agent, on publish and non-publish ticks, in steady state (prediction
   cache warm);
3. how the cost grows with the number of followers (the paper's four plants
   repeated on a chain-with-back-edges graph, 40 s at the default rates, 4, 16,
   32 and 64 followers): per size the CPU per agent and tick, and the slope of
   the cost against the number of agents (log-log: 1 is linear) and per added
   follower.

The gains are the paper's printed ones (cost does not depend on their values,
and no LMI is solved).  Figures depend on the machine's load: this one has 2
cores shared with other work, so run it twice and take the lower figures.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agentd.model import build_agent  # noqa: E402
from reproduce import AgentLaw, Laws, PRINTED_K, printed_gains  # noqa: E402  (bench/reproduce.py)
from agentd.simulate import SimConfig, simulate  # noqa: E402
from design.regulator import solve_regulator  # noqa: E402
import scenario  # noqa: E402
from scenario import load_scenario  # noqa: E402
from mascore.wire import Envelope  # noqa: E402

PAPER_A = ROOT / "deploy" / "scenarios" / "paper_a.toml"


def scaled_scenario(n_followers: int):
    """The paper's scenario with ``n_followers`` followers: plants 1..4 repeated,
    edges 0 -> 1, k-1 -> k and (every other k) k -> k-1, the paper's delay
    profiles cycled over the links."""
    doc = load_scenario(PAPER_A).document
    base = {f["id"]: f for f in doc["followers"]}
    obs_profiles = [lk["profile"] for lk in doc["links"] if lk["kind"] == "obs"]
    act_profiles = {lk["src"]: lk["profile"] for lk in doc["links"] if lk["kind"] == "act"}
    followers, edges, links, kinds = [], [], [], {}
    for k in range(1, n_followers + 1):
        kind = (k - 1) % 4 + 1
        kinds[k] = kind
        followers.append({**base[kind], "id": k})
        links.append({"kind": "act", "src": k, "dst": k, "profile": act_profiles[kind]})
    pairs = [(0, 1)] + [(k - 1, k) for k in range(2, n_followers + 1)]
    pairs += [(k, k - 1) for k in range(3, n_followers + 1, 2)]
    for j, (s, t) in enumerate(pairs):
        edges.append({"src": s, "dst": t, "weight": 1.0})
        links.append({"kind": "obs", "src": s, "dst": t, "profile": obs_profiles[j % len(obs_profiles)]})
    scn = scenario.replace(load_scenario(PAPER_A), {
        "name": f"scaled-{n_followers}", "followers": followers, "links": links,
        "graph.edges": edges})
    laws = {}
    for f in scn.followers:
        K = PRINTED_K[kinds[f.id]]
        r = solve_regulator(f.A, f.B, f.C, scn.leader.A, scn.leader.C)
        laws[f.id] = AgentLaw(f.id, K, r.U - K @ r.X, r.X, r.U, "printed K")
    return scn, Laws(laws, "printed K")


def hot_path(scn, gains, ticks: int = 4000) -> dict:
    """Microseconds per step of each agent with messages arriving every publish tick."""
    cfg = SimConfig()
    dt, every = cfg.dt, cfg.publish_every
    out = {}
    for i in (0, *scn.ids):
        a = build_agent(scn, i, gains if i else None, dt, every)
        s = a.initial_state()
        n0 = scn.leader.n
        inbox_of = {}
        pub, quiet = [], []
        for k in range(ticks):
            t = k * dt
            box = []
            if i and k % every == 0 and k >= 2:
                # one fresh sample per in-link and a command, 1.3 s old (on the tick grid)
                ts = int(round((t - 1.3) * 1e9)) if t > 1.3 else 0
                box = [Envelope("b", "obs", src, k, ts, (0.1,) * n0) for src in a.in_links]
                box.append(Envelope("b", "act", i, k, ts, (0.0,) * a.p))
            c0 = time.perf_counter()
            s, _ = a.step(t, s, box)
            c1 = time.perf_counter()
            if k >= ticks // 4:
                (pub if k % every == 0 else quiet).append(c1 - c0)
        out[str(i)] = {"publish_tick_us": 1e6 * float(np.median(pub)),
                       "quiet_tick_us": 1e6 * float(np.median(quiet)),
                       "in_links": len(a.in_links)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 s instead of 400 s, fewer sizes")
    ap.add_argument("--repeat", type=int, default=2,
                    help="runs per figure; the fastest is reported (default 2: the machine is shared)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--doc", help="replace the bench block of this markdown file (and write "
                                  "figures/bench_scaling.png beside it)")
    a = ap.parse_args(argv)
    scn = load_scenario(PAPER_A)
    gains = printed_gains(scn)
    duration = 100.0 if a.quick else 400.0
    res_all: dict = {"repeat": max(1, a.repeat), "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                 "load_avg_1m": os.getloadavg()[0]}}

    cfg = SimConfig(duration=duration)
    best = None
    for _ in range(max(1, a.repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        r = simulate(scn, gains, cfg)
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or r.wall_s < best[0].wall_s:
            best = (r, total, cpu)
    r, total, cpu = best
    print(f"paper run: {duration:g} s at 200 Hz ticks / 100 Hz messages: "
          f"{r.wall_s:.2f} s wall loop, {total:.2f} s with summary ({cpu:.2f} s CPU) "
          f"({r.stats['simulation']['agent_steps_per_s']:.0f} agent steps/s; target <= 10 s for 400 s)")
    res_all["paper_run"] = {"duration": duration, "loop_s": r.wall_s, "total_s": total, "cpu_s": cpu,
                            "agent_steps_per_s": r.stats["simulation"]["agent_steps_per_s"]}

    rm = simulate(scn, gains, SimConfig(duration=duration, measure=True))
    sim = rm.stats["simulation"]
    rest = sim["wall_s"] - sim["model_s"] - sim["scheduler_s"]
    print(f"  breakdown (timed run, {sim['wall_s']:.2f} s): model (merges and batched tick) {sim['model_s']:.2f} s "
          f"({100 * sim['model_s'] / sim['wall_s']:.0f} %), netem scheduler {sim['scheduler_s']:.2f} s "
          f"({100 * sim['scheduler_s'] / sim['wall_s']:.0f} %), driver and timing {rest:.2f} s")
    print("  model per agent (s): " + ", ".join(f"{k}: {v:.2f}" for k, v in sim["model_s_per_agent"].items()))
    res_all["breakdown"] = {"wall_s": sim["wall_s"], "model_s": sim["model_s"],
                            "scheduler_s": sim["scheduler_s"], "driver_s": rest,
                            "model_s_per_agent": sim["model_s_per_agent"]}

    hp = hot_path(scn, gains)
    print("model hot path, median us per step (publish tick / quiet tick):")
    for k, v in hp.items():
        print(f"  agent {k} ({v['in_links']} in-links): {v['publish_tick_us']:.1f} / {v['quiet_tick_us']:.1f}")
    res_all["hot_path_us"] = hp

    sizes = (4, 8, 16) if a.quick else (4, 16, 32, 64)
    print("scaling (40 s at the default rates):")
    scaling = []
    for n in sizes:
        s, g = scaled_scenario(n)
        best = None
        for _ in range(max(1, a.repeat)):
            c0 = time.process_time()
            rr = simulate(s, g, SimConfig(duration=40.0))
            cpu = time.process_time() - c0
            if best is None or rr.wall_s < best[0].wall_s:
                best = (rr, cpu)
        rr, cpu = best
        per = rr.wall_s / 40.0
        row = {"followers": n, "links": len(s.links), "wall_s": rr.wall_s, "cpu_s": cpu,
               "wall_per_scenario_s": per, "projected_400s": per * 400.0,
               "cpu_us_per_agent_tick": 1e6 * cpu / (rr.stats["simulation"]["ticks"] * (n + 1)),
               "load_avg_1m": os.getloadavg()[0]}
        if scaling:                       # against the previous size
            p = scaling[-1]
            row["slope"] = (math.log(cpu / p["cpu_s"]) / math.log((n + 1) / (p["followers"] + 1)))
            row["ms_per_follower"] = 1e3 * (cpu - p["cpu_s"]) / 40.0 / (n - p["followers"])
        scaling.append(row)
        print(f"  {n:3d} followers, {len(s.links):3d} links: {rr.wall_s:6.2f} s wall, {cpu:6.2f} s CPU "
              f"({per * 1e3:.1f} ms wall per scenario second; 400 s would take {per * 400:.0f} s; "
              f"{row['cpu_us_per_agent_tick']:.1f} us CPU per agent tick"
              + (f"; slope {row['slope']:.2f}, {row['ms_per_follower']:.2f} ms CPU per scenario "
                 f"second per added follower" if "slope" in row else "")
              + f"; load {row['load_avg_1m']:.1f})")
    res_all["scaling"] = scaling
    if len(scaling) > 1:
        a0, a1 = scaling[0], scaling[-1]
        res_all["scaling_slope"] = (math.log(a1["cpu_s"] / a0["cpu_s"])
                                    / math.log((a1["followers"] + 1) / (a0["followers"] + 1)))
        print(f"  slope of the CPU cost against the agents, {a0['followers']} to "
              f"{a1['followers']} followers (log-log, 1 = linear): {res_all['scaling_slope']:.2f}")
    res_all["machine"]["load_avg_1m_end"] = os.getloadavg()[0]
    print(f"load average (1 min) at start / end: {res_all['machine']['load_avg_1m']:.2f} / "
          f"{res_all['machine']['load_avg_1m_end']:.2f} on {os.cpu_count()} cpus")
    if a.json:
        Path(a.json).write_text(json.dumps(res_all, indent=1) + "\n")
    if a.doc:
        write_doc(Path(a.doc), res_all, a.quick)
    return 0


def write_doc(path: Path, r: dict, quick: bool) -> None:
    from agentd.plots import plot_xy
    from reproduce import update_doc

    fig = path.parent / "figures" / "bench_scaling.png"
    sc = r["scaling"]
    plot_xy([{"x": [s["followers"] for s in sc], "y": [s["wall_per_scenario_s"] * 1e3 for s in sc],
              "label": "wall ms per scenario second"}], fig, "followers", "wall ms / scenario s",
            title="Simulation cost against the number of followers (200 Hz ticks, 100 Hz messages)",
            logx=True, logy=True)
    p, b, m = r["paper_run"], r["breakdown"], r["machine"]
    lines = [
        "Command: `python bench/bench_simulate.py" + (" --quick" if quick else "") + " --doc docs/simulation.md`"
        f" (the fastest of {r['repeat']} runs per figure)"
        f" (Python {m['python']}, {m['cpus']} cores shared with other work: load average "
        f"{m['load_avg_1m']:.1f} at the start, {m['load_avg_1m_end']:.1f} at the end, so these are "
        "figures under load).",
        "",
        f"- The paper's {p['duration']:g} s run at the daemon's default rates (200 Hz ticks, 100 Hz "
        f"messages, time scale 1): **{p['loop_s']:.1f} s** wall for the loop, {p['total_s']:.1f} s with "
        f"the summary ({p['cpu_s']:.1f} s CPU; {p['agent_steps_per_s']:.0f} agent steps per second; "
        "target 10 s).",
        f"- Where the time goes (a second run with the parts timed): the model (the merges "
        f"of the arrived messages and the followers' batched tick) "
        f"{b['model_s']:.1f} s ({100 * b['model_s'] / b['wall_s']:.0f} %), netem's scheduler "
        f"{b['scheduler_s']:.1f} s ({100 * b['scheduler_s'] / b['wall_s']:.0f} %), the driver "
        f"{b['driver_s']:.1f} s.",
        "- The daemon's hot path, median microseconds per `step` call of one agent (publish "
        "tick / quiet tick): "
        + "; ".join(f"agent {k} ({v['in_links']} in-links) {v['publish_tick_us']:.1f} / "
                    f"{v['quiet_tick_us']:.1f}" for k, v in r["hot_path_us"].items()) + ".",
        "",
        "| followers | links | wall for 40 s (s) | CPU for 40 s (s) | wall ms per scenario second "
        "| 400 s would take (s) | CPU us per agent tick | slope (log-log) | CPU ms per scenario s "
        "per added follower | load average |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in sc:
        slope = f"{s['slope']:.2f}" if "slope" in s else "-"
        per_f = f"{s['ms_per_follower']:.2f}" if "ms_per_follower" in s else "-"
        lines.append(f"| {s['followers']} | {s['links']} | {s['wall_s']:.2f} | {s['cpu_s']:.2f} | "
                     f"{s['wall_per_scenario_s'] * 1e3:.1f} | {s['projected_400s']:.0f} | "
                     f"{s['cpu_us_per_agent_tick']:.1f} | {slope} | {per_f} | "
                     f"{s.get('load_avg_1m', float('nan')):.1f} |")
    slope = r.get("scaling_slope")
    lines += ["", (f"Slope of the CPU cost against the number of agents from {sc[0]['followers']} to "
                   f"{sc[-1]['followers']} followers (log-log, 1 = linear): **{slope:.2f}**. "
                   if slope is not None else "")
              + "The followers of one state layout step together (`agentd.lockstep`: one batched "
              "product per group and tick, bit for bit the agents' own `step`), so the cost per "
              "agent and tick is flat; what is left grows with the messages: each costs netem's "
              "scheduler (a paper link's grid release, a network link's heap push and pop) and the "
              "receiver's merge with its prediction `e^{A0 age}`, one Python call each. The 40 s "
              "runs include the start-up, when every new message age costs a product in the "
              "model's prediction table, so their per-second cost is a little higher than a 400 s "
              "run's.", "", "![scaling](figures/bench_scaling.png)"]
    update_doc(path, {"bench": "\n".join(lines)})


if __name__ == "__main__":
    sys.exit(main())
