"""The routed layout's cost against its number of hosts: N followers on H namespace hosts.

    .venv/bin/python bench/bench_hosts.py [--followers 32] [--hosts 1,2,4] [--seconds 30]
        [--warmup 8] [--duration 50] [--tick-hz 100] [--publish-hz 50]
        [--publication staggered|aligned] [--types 3] [--seed 1] [--degree 1.5]
        [--floor-seconds 15] [--json] [--keep] [-- RUN_CLUSTER_ARGS...]

Root and iproute2 (network namespaces).  One scenario, ``design generate`` of
``--followers`` followers (as bench/bench_scale.py, its gains once), and its floor
(bench/floor_cluster.py: the same processes and message pattern on loopback, no work).
Then for each H in ``--hosts``, in order: ``deploy/netns/up.sh PREFIX SCN PLAN H``
(H namespace hosts on one bridge, each with its own router, the routers meshed, netem
shard k/H for the links into its own agents, agent i on host i % H, the sink and the
monitor on host 0), ``deploy/run_cluster.sh SCN --netns-plan PLAN`` in its default
secure mode at time scale 1, and ``deploy/netns/down.sh``.  After ``--warmup`` scenario
seconds it samples every process's CPU for ``--seconds`` (``/proc``, as
bench/bench_footprint.py) and sums it per host; from the run come the agents' tick
lateness and overruns (their stats), netem's own release error (its per-link p99, the
worst link of every shard, from ``summary.json``) and the live-against-simulation
verdict.  The hosts share this machine's cores: the table is what each host costs and
what meshing routers adds, not a speed-up.  Prints the table (``--json``: one JSON
document on stdout, the table on stderr).  Exit 0, 1 when a run failed, 2 for bad
options.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from types import SimpleNamespace

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "bench")]

import bench_footprint as fp  # noqa: E402
from bench_scale import prepare, run_floor  # noqa: E402

NETNS = ROOT / "deploy" / "netns"


def log(msg: str) -> None:
    print(f"bench_hosts: {msg}", file=sys.stderr, flush=True)


def plan_hosts(plan: pathlib.Path) -> dict[str, int]:
    """``role -> host index`` of a routed namespace plan (its namespaces end in ``-h<k>``)."""
    out = {}
    for line in plan.read_text().splitlines():
        parts = line.split()
        if len(parts) == 3 and not parts[0].startswith("#"):
            out[parts[0]] = int(re.search(r"-h([0-9]+)$", parts[1]).group(1))
    return out


def run_hosts(h: int, scen: pathlib.Path, gains: pathlib.Path, args, work: pathlib.Path,
              n: int) -> dict:
    prefix = f"bh{os.getpid() % 10000}x{h}"
    plan = work / f"plan{h}"
    run_dir = work / f"run{h}"
    logf = work / f"run{h}.log"
    subprocess.run([str(NETNS / "up.sh"), prefix, str(scen), str(plan), str(h)], check=True,
                   capture_output=True, text=True, timeout=300)
    proc = None
    try:
        cmd = [str(ROOT / "deploy" / "run_cluster.sh"), str(scen), "--netns-plan", str(plan),
               "--duration", f"{args.duration:g}", "--viewer", "none", "--run-dir",
               str(run_dir), "--gains", str(gains), *args.extra]
        with open(logf, "w") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        fp.wait_for(lambda: "epoch_ns" in fp.read_env(run_dir) or proc.poll() is not None,
                    900, "the cluster")
        if proc.poll() is not None:
            raise RuntimeError(f"run_cluster.sh exited with {proc.returncode} (log {logf})")
        epoch_s = int(fp.read_env(run_dir)["epoch_ns"]) * 1e-9
        fp.wait_for(lambda: time.time() > epoch_s + args.warmup, 600, "the warm-up")
        sampler = fp.CpuSampler(fp.read_pids(run_dir))
        sampler.start()
        time.sleep(args.seconds)
        cpu = sampler.stop()
        rc = proc.wait(timeout=args.duration + 900)
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
        subprocess.run([str(NETNS / "down.sh"), prefix], capture_output=True, timeout=120)
    if rc not in (0, 3, 4):
        raise RuntimeError(f"run_cluster.sh exited with {rc} (log {logf})")
    where = plan_hosts(plan)
    per_host = [0.0] * h
    for role, v in cpu["cpu"].items():
        if v == v:
            per_host[where[role]] += v
    kind = {}
    for role, v in cpu["cpu"].items():
        k = re.sub(r"[0-9]+$", "", role)
        kind[k] = kind.get(k, 0.0) + (v if v == v else 0.0)
    stats = [json.loads(f.read_text()) for f in sorted((run_dir / "stats").glob("agent*.json"))]
    if len(stats) != n + 1:
        raise RuntimeError(f"{len(stats)} agent stats files of {n + 1} (log {logf})")
    summary = json.loads((run_dir / "summary.json").read_text())
    shards = summary["counters"]["netem"]["shards"]
    release = max((c["error"]["p99_ns"] * 1e-6 for s in shards.values()
                   for c in s["links"].values() if c["error"]["count"]), default=float("nan"))
    vd = summary.get("verdict", {})
    ticks = sum(st["ticks"] for st in stats)
    out = {"hosts": h, "total": cpu["total"], "per_host": per_host, "by_kind": kind,
           "steal": cpu["steal"], "gone": cpu["gone"], "shards": len(shards),
           "lateness_p99_ms": max(st["lateness_ms"]["p99"] for st in stats),
           "overrun_pct_run": 100.0 * sum(st["overruns"] for st in stats) / max(1, ticks),
           "release_p99_ms": release, "live_vs_sim": vd.get("worst_relative"),
           "match": vd.get("match"), "run_rc": rc, "kept_up": rc != 4}
    if args.keep:
        out["run_dir"] = str(run_dir)
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
    return out


def table(rows: list[dict], floor: dict | None) -> str:
    head = (f"{'hosts':>5} {'CPU %':>7} {'per host %':>18} {'routers':>8} {'netem':>7} "
            f"{'agents':>7} {'lat p99':>8} {'overruns':>9} {'release':>8} {'vs sim':>7} "
            f"{'steal':>6}  rc")
    lines = [head, "-" * len(head)]
    for r in rows:
        ph = r["per_host"]
        k = r["by_kind"]
        spread = (f"{ph[0]:.0f}" if len(ph) == 1 else f"{min(ph):.0f}-{max(ph):.0f}"
                  f" (h0 {ph[0]:.0f})")
        vs = r["live_vs_sim"]
        lines.append(
            f"{r['hosts']:>5} {r['total']:>7.1f} {spread:>18} {k.get('router', 0):>8.1f} "
            f"{k.get('netem', 0):>7.1f} {k.get('agent', 0):>7.1f} "
            f"{r['lateness_p99_ms']:>6.2f}ms {r['overrun_pct_run']:>8.3f}% "
            f"{r['release_p99_ms']:>6.2f}ms {'-' if vs is None else f'{100 * vs:.2f}%':>7} "
            f"{r['steal']:>5.1f}%  {r['run_rc']}")
    if floor:
        lines.append(f"floor (bench/floor_cluster.py, loopback, no work): CPU "
                     f"{floor['total']:.1f} %, lateness p99 {floor['lateness_p99_ms']:.2f} ms, "
                     f"delivery error p99 at its subscriber {floor['release_p99_ms']:.2f} ms "
                     "(the release column is netem's own)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--followers", type=int, default=32)
    ap.add_argument("--hosts", default="1,2,4", help="numbers of hosts, comma-separated")
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window (wall s)")
    ap.add_argument("--warmup", type=float, default=8.0, help="scenario s before it")
    ap.add_argument("--duration", type=float, default=50.0, help="scenario s of each run")
    ap.add_argument("--tick-hz", type=float, default=100.0)
    ap.add_argument("--publish-hz", type=float, default=50.0)
    ap.add_argument("--publication", choices=("aligned", "staggered"), default="staggered")
    ap.add_argument("--types", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--degree", type=float, default=1.5)
    ap.add_argument("--floor-seconds", type=float, default=15.0,
                    help="window of the floor run (bench/floor_cluster.py; 0: none)")
    ap.add_argument("--json", action="store_true", help="one JSON document on stdout")
    ap.add_argument("--keep", action="store_true", help="keep the scenario, plans and runs")
    ap.add_argument("extra", nargs="*", help="more run_cluster.sh options (after --)")
    args = ap.parse_args(argv)
    try:
        hosts = [int(x) for x in args.hosts.split(",") if x.strip()]
    except ValueError:
        hosts = []
    if not hosts or any(not 1 <= h <= 99 for h in hosts):
        print(f"bench_hosts: --hosts: expected integers 1..99, got {args.hosts!r}",
              file=sys.stderr)
        return 2
    if args.followers < 1 or not (args.seconds > 0 and args.warmup >= 0
                                  and args.warmup + args.seconds + 3 <= args.duration):
        print("bench_hosts: need --followers >= 1 and --warmup + --seconds + 3 <= --duration",
              file=sys.stderr)
        return 2
    if os.geteuid() != 0:
        print("bench_hosts: network namespaces need root", file=sys.stderr)
        return 2
    work = pathlib.Path(tempfile.mkdtemp(prefix="hosts-"))
    rows, failed = [], None
    gen = SimpleNamespace(types=args.types, seed=args.seed, degree=args.degree,
                          duration=args.duration, tick_hz=args.tick_hz,
                          publish_hz=args.publish_hz, publication=args.publication,
                          floor_seconds=args.floor_seconds)
    try:
        scen, gains, info = prepare(args.followers, gen, work)
        log(f"N = {args.followers}: {info['edges']} edges, gains in {info['gains_s']:.1f} s; "
            "the floor")
        floor = run_floor(scen, gen)
        for h in hosts:
            log(f"{h} host(s): up, run ({args.duration:g} s, window {args.seconds:g} s after "
                f"{args.warmup:g} s), down")
            try:
                r = run_hosts(h, scen, gains, args, work, args.followers)
            except (RuntimeError, subprocess.SubprocessError, OSError, KeyError) as exc:
                log(f"{h} host(s): the run failed: {exc}")
                failed = f"{h} hosts: {exc}"
                break
            rows.append(r)
            log(f"{h} host(s): total {r['total']:.1f} %, lateness p99 "
                f"{r['lateness_p99_ms']:.2f} ms, live vs sim {r['live_vs_sim']}")
    finally:
        if args.keep or failed:
            log(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    conditions = {"followers": args.followers, "hosts": hosts, "seconds": args.seconds,
                  "warmup": args.warmup, "duration": args.duration, "tick_hz": args.tick_hz,
                  "publish_hz": args.publish_hz, "publication": args.publication,
                  "types": args.types, "seed": args.seed, "degree": args.degree,
                  "extra": args.extra}
    text = table(rows, floor if rows else None)
    print(text, file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps({"conditions": conditions, "floor": floor if rows else None,
                          "rows": rows, "failed": failed}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
