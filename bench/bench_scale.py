"""The live cluster's cost against its size: N = 4, 8, 16, 32, ... generated followers.

    .venv/bin/python bench/bench_scale.py [--sizes 4,8,16,32,64] [--seconds 40] [--warmup 12]
        [--duration 60] [--types 3] [--seed 1] [--degree 1.5] [--cores C]
        [--publication aligned|staggered] [--floor-seconds 15] [--tick-hz 200]
        [--publish-hz 100]
        [--plot docs/figures/scale.png | --no-plot] [--all] [--json] [--keep]
        [-- RUN_CLUSTER_ARGS...]

For each N in ``--sizes``, in order:

1. ``design generate`` (:mod:`design.generate`): N followers of ``--types`` paper plant
   types on a random digraph of mean in-degree ``--degree``, the paper's delays, a
   ``--duration`` of 60 scenario seconds (the paper's 400 s would make every size a
   seven-minute run); the gains once (``design gains``, timed).
2. Its floor: ``bench/floor_cluster.py`` on the same scenario for ``--floor-seconds``
   (the same processes and message pattern over Zenoh, with no work): CPU, the agents'
   wake lateness and the delivery error of a release exactly on time.
3. The live run, ``deploy/run_cluster.sh`` in its default layout (secure mode, netem as
   the Zenoh router, agents without Rerun, the monitor logging to the Rerun sink, viewer
   none, time scale 1, free ports), with its offline simulation and comparison at the
   end.  After ``--warmup`` s it samples for ``--seconds`` every process's CPU
   (``/proc``, as bench/bench_footprint.py), the hypervisor's steal and the load
   average, and an independent subscriber (bench/benchlib_footprint.py) records the
   release error of every delivered sample and counts netem's messages.
4. From the run: every agent's tick lateness, overruns and peak RSS (its stats file),
   its publications (netem's input), and the worst relative difference of the RMS
   errors between the live run and the simulation over the phases
   (``summary.json``'s verdict, from ``agentd compare``).

It stops after the first N at which the host saturates: total CPU at 90 % of the cores
or more, tick lateness p99 above 2 ms or overruns above 0.1 % of ticks (the run failing
counts too; ``--all`` runs the remaining sizes anyway, a failed run still ends it).  It
reports the largest N that meets every budget (lateness p99 <= 2 ms, overruns in the
window <= 0.1 %, release error p99 <= 1.5x its floor, or 2 ms without a floor run; the
CPU is bounded by the cores, not budgeted) and what the next N missed, the CPU per added follower (the least-squares
slope of the total over the sizes that kept up), prints a table, writes the plot, and with ``--json`` prints one JSON document (the table
goes to stderr).  Exit 0; 2 for bad options.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "bench")]

import bench_footprint as fp  # noqa: E402
from benchlib_scale import (BUDGETS, budget_misses, plot, run_log_reasons,  # noqa: E402
                            saturation, table, verdict_lines)

BIN = pathlib.Path(sys.executable).parent


def log(msg: str) -> None:
    print(f"bench_scale: {msg}", file=sys.stderr, flush=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.2)
    raise RuntimeError(f"{what} not ready after {timeout:.0f} s")


def prepare(n: int, args, work: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path, dict]:
    """The generated scenario of ``n`` followers and its gains (computed once)."""
    from design.generate import GenerateParams, generate, scenario_toml

    prm = GenerateParams(followers=n, types=min(args.types, n), seed=args.seed,
                         degree=min(args.degree, float(n)), duration=args.duration,
                         tick_hz=args.tick_hz, publish_hz=args.publish_hz,
                         publication=args.publication)
    doc = generate(prm)
    scen = work / f"gen{n}.toml"
    scen.write_text(scenario_toml(doc, f"bench/bench_scale.py, N = {n}"))
    gains = work / f"gen{n}.gains.json"
    t0 = time.monotonic()
    r = subprocess.run([str(BIN / "design"), "gains", str(scen), "-o", str(gains)],
                       capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"design gains failed for N = {n}: {r.stderr.strip()[-400:]}")
    return scen, gains, {"edges": len(doc["graph"]["edges"]), "types": prm.types,
                         "gains_s": time.monotonic() - t0}


def host_busy_ticks() -> int:
    """Busy CPU ticks of the whole host so far (``/proc/stat``: user, nice, system, irq,
    softirq; steal and idle excluded)."""
    v = [int(x) for x in open("/proc/stat").readline().split()[1:]]
    return v[0] + v[1] + v[2] + v[5] + v[6]


def netem_input(stats: list[dict]) -> tuple[float, float]:
    """Messages per wall second the agents sent netem (a period bundle, obs and act, per
    publication tick: one per obs) and the monitor (tel rows, ``--tel-batch`` 10 to a
    message), from their stats files (whole run)."""
    raw = tel = 0.0
    for st in stats:
        w = max(1e-9, st["wall_seconds"])
        pub = st.get("published", {})
        raw += pub.get("obs", 0) / w
        tel += pub.get("tel", 0) / 10.0 / w
    return raw, tel


def run_floor(scen: pathlib.Path, args) -> dict | None:
    """The floor of size ``n`` (bench/floor_cluster.py on the same scenario: the same
    processes and message pattern, no work): CPU, wake lateness and delivery error."""
    if args.floor_seconds <= 0:
        return None
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "floor_cluster.py"), str(scen),
                        "--seconds", f"{args.floor_seconds:g}", "--warmup", "3"],
                       capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(f"floor_cluster.py failed: {r.stderr.strip()[-400:]}")
    d = json.loads(r.stdout.strip().splitlines()[-1])
    return {"total": d["total"], "lateness_p99_ms": d["lateness_floor"].get("p99_ms"),
            "release_p99_ms": d["delivery_floor"].get("p99_ms"), "steal": d.get("steal")}


def run_size(n: int, args, work: pathlib.Path) -> dict:
    from benchlib_footprint import DelaySubscriber

    from mascore.security import load_identity

    scen, gains, info = prepare(n, args, work)
    floor = run_floor(scen, args)
    run_dir = work / f"run{n}"
    run_dir.mkdir()
    extra = list(args.extra)
    secure = "--insecure" not in extra
    if secure and "--tls-dir" not in extra:
        subprocess.run([str(BIN / "agentd"), "certs", str(scen), "--run-id",
                        f"scale{n}x{os.getpid()}", "--tls-dir", str(run_dir / "tls"),
                        "--probe", "probe"], check=True, capture_output=True)
        extra += ["--tls-dir", str(run_dir / "tls")]
    cmd = [str(ROOT / "deploy" / "run_cluster.sh"), str(scen), "--duration", f"{args.duration:g}",
           "--viewer", "none", "--run-dir", str(run_dir), "--gains", str(gains),
           "--router-port", str(free_port()), "--grpc-port", str(free_port()), *extra]
    load_before = os.getloadavg()[0]
    logf = open(work / f"run{n}.log", "w")
    proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)
    sub = None
    out = dict(info, N=n, secure=secure, load_before=load_before, floor=floor)
    try:
        wait_for(lambda: "epoch_ns" in fp.read_env(run_dir) or proc.poll() is not None,
                 900, "the cluster")
        if proc.poll() is not None:
            raise RuntimeError(f"run_cluster.sh exited with {proc.returncode} (log {logf.name})")
        env = fp.read_env(run_dir)
        tls = env.get("tls_dir") or None
        sub = DelaySubscriber(str(scen), env["run_id"], int(env["epoch_ns"]),
                              float(env["time_scale"]), env["connect"],
                              security=load_identity(tls, "probe") if tls else None)
        epoch_s = int(env["epoch_ns"]) * 1e-9
        wait_for(lambda: time.time() > epoch_s + args.warmup, 600, "the warm-up")
        sampler = fp.CpuSampler(fp.read_pids(run_dir))
        sub.reset()
        busy0, self0 = host_busy_ticks(), fp.cpu_ticks(os.getpid())
        sampler.start()
        time.sleep(args.seconds)
        cpu = sampler.stop()
        busy = 100.0 * (host_busy_ticks() - busy0) / fp.HZ / cpu["window_s"]
        bench = 100.0 * (fp.cpu_ticks(os.getpid()) - self0) / fp.HZ / cpu["window_s"]
        out["others"] = max(0.0, busy - cpu["total"] - bench)
        out["bench_self"] = bench
        out["load_window"] = os.getloadavg()[0]
        delays = sub.snapshot()
        sub.close()
        sub = None
        rc = proc.wait(timeout=args.duration + 900)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
        if sub is not None:
            sub.close()
    logf.close()
    why = run_log_reasons(pathlib.Path(logf.name).read_text(errors="replace"))
    # 3: the run does not match the prediction; 4: the host did not keep up (both measured)
    if rc not in (0, 3, 4):
        raise RuntimeError(f"run_cluster.sh exited with {rc} (log {logf.name})"
                           + "".join(f"; {w}" for w in why))
    stats = [json.loads(f.read_text()) for f in sorted((run_dir / "stats").glob("agent*.json"))]
    if len(stats) != n + 1:
        raise RuntimeError(f"{len(stats)} agent stats files of {n + 1} (log {logf.name})")
    agent_cpu = [v for r, v in cpu["cpu"].items() if r.startswith("agent") and v == v] or [
        float("nan")]
    if cpu.get("gone"):     # restarted in the window: the total leaves their share out
        why = [*why, f"restarted in the window (CPU not counted): {', '.join(cpu['gone'])}"]
    rss = [st["max_rss_mb"] for st in stats]
    raw_in, tel = netem_input(stats)
    sent = delays["messages"] / cpu["window_s"]
    summary = json.loads((run_dir / "summary.json").read_text())
    vd = summary.get("verdict", {})
    ticks = sum(st["ticks"] for st in stats)
    out.update(
        total=cpu["total"], cpu=cpu["cpu"], steal=cpu["steal"], window_s=cpu["window_s"],
        agent_cpu_mean=sum(agent_cpu) / len(agent_cpu), agent_cpu_max=max(agent_cpu),
        rss_mean=sum(rss) / len(rss), rss_max=max(rss),
        msgs={"in": raw_in, "out": sent, "tel": tel, "total": raw_in + sent + tel,
              "samples_out": delays["samples"] / cpu["window_s"]},
        lateness_p99_ms=max(st["lateness_ms"]["p99"] for st in stats),
        overruns=sum(st["overruns"] for st in stats), ticks=ticks,
        release=delays,
        live_vs_sim=vd.get("worst_relative"), live_vs_sim_where=vd.get("where"),
        match=vd.get("match"), run_rc=rc, kept_up=rc != 4, run_notes=why)
    out["overrun_pct_run"] = 100.0 * out["overruns"] / max(1, ticks)
    # the budget's figure: the overruns in the window (the ticks whose scenario time is in
    # it, time scale 1), from the ticks the agents logged (all of them unless capped)
    from scenario import load_scenario

    dt = float(env["time_scale"]) / load_scenario(scen).runtime.tick_hz
    logged = all(len(st.get("overrun_ticks", ())) == st["overruns"] for st in stats)
    if logged:
        k0, k1 = args.warmup / dt, (args.warmup + args.seconds) / dt
        inside = sum(k0 <= k < k1 for st in stats for k in st["overrun_ticks"])
        out["overruns_window"] = inside
        out["overrun_pct"] = 100.0 * inside / max(1.0, (k1 - k0) * len(stats))
    else:
        out["overrun_pct"] = out["overrun_pct_run"]
    if args.keep:
        out["run_dir"] = str(run_dir)
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
        (work / f"run{n}.log").unlink(missing_ok=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="4,8,16,32,64", help="N, comma-separated, increasing")
    ap.add_argument("--seconds", type=float, default=40.0, help="measured window (wall s)")
    ap.add_argument("--warmup", type=float, default=12.0, help="scenario s before it")
    ap.add_argument("--duration", type=float, default=60.0, help="scenario s of each run")
    ap.add_argument("--types", type=int, default=3, help="plant types (1..3)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--floor-seconds", type=float, default=15.0,
                    help="window of each size's floor run (bench/floor_cluster.py; 0: none)")
    ap.add_argument("--publication", choices=("aligned", "staggered"), default="aligned",
                    help="the scenarios' runtime.publication")
    ap.add_argument("--tick-hz", type=float, default=200.0, help="the scenarios' tick rate")
    ap.add_argument("--publish-hz", type=float, default=100.0,
                    help="the scenarios' message rate (divides --tick-hz)")
    ap.add_argument("--degree", type=float, default=1.5, help="mean in-degree")
    ap.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)),
                    help="the host's cores (saturation at 90 %% of them)")
    ap.add_argument("--plot", default=str(ROOT / "docs" / "figures" / "scale.png"))
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--json", action="store_true", help="one JSON document on stdout")
    ap.add_argument("--keep", action="store_true", help="keep scenarios, gains and runs")
    ap.add_argument("--all", action="store_true",
                    help="run every size, past the first that saturates (the stop is reported)")
    ap.add_argument("extra", nargs="*", help="more run_cluster.sh options (after --)")
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        sizes = []
    if not sizes or any(n < 1 for n in sizes) or sizes != sorted(set(sizes)):
        print(f"bench_scale: --sizes: expected increasing integers >= 1, got {args.sizes!r}",
              file=sys.stderr)
        return 2
    if not (args.seconds > 0 and args.warmup >= 0
            and args.warmup + args.seconds + 3 <= args.duration):
        print(f"bench_scale: --warmup + --seconds + 3 must be <= --duration "
              f"({args.warmup:g} + {args.seconds:g} + 3 > {args.duration:g})", file=sys.stderr)
        return 2
    work = pathlib.Path(tempfile.mkdtemp(prefix="scale-"))
    rows, stop = [], None
    try:
        for n in sizes:
            log(f"N = {n}: generate, gains, run ({args.duration:g} s, window {args.seconds:g} s "
                f"after {args.warmup:g} s)")
            try:
                r = run_size(n, args, work)
            except (RuntimeError, subprocess.SubprocessError, OSError, KeyError,
                    ValueError) as exc:
                log(f"N = {n}: the run failed: {exc}")
                stop = stop or {"N": n, "reasons": [f"the run failed: {exc}"]}
                break
            rows.append(r)
            log(f"N = {n}: total {r['total']:.1f} %, lateness p99 {r['lateness_p99_ms']:.2f} ms, "
                f"overruns {r['overrun_pct']:.3f} %, release p99 {r['release']['p99_ms']:.2f} ms")
            sat = saturation(r, args.cores)
            if sat and stop is None:
                stop = {"N": n, "reasons": sat}
            if stop is not None and not args.all:
                break
    finally:
        if args.keep or (stop and stop["reasons"][0].startswith("the run failed")):
            log(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    ok = [r["N"] for r in rows if not budget_misses(r)]
    best = max(ok) if ok else None
    after = next((r for r in rows if best is None or r["N"] > best), None)
    conditions = {"sizes": sizes, "seconds": args.seconds, "warmup": args.warmup,
                  "duration": args.duration, "types": args.types, "seed": args.seed,
                  "degree": args.degree, "cores": args.cores, "extra": args.extra,
                  "publication": args.publication, "floor_seconds": args.floor_seconds,
                  "tick_hz": args.tick_hz, "publish_hz": args.publish_hz}
    text = "\n".join([table(rows), *verdict_lines(rows, best, after, stop, args.cores)])
    print(text, file=sys.stderr if args.json else sys.stdout)
    if rows and not args.no_plot:
        plot(rows, args.plot, args.cores, conditions)
        log(f"plot {args.plot}")
    if args.json:
        print(json.dumps({"conditions": conditions, "budgets": BUDGETS, "sizes": rows,
                          "largest_within_budgets": best,
                          "next_misses": budget_misses(after) if after else [],
                          "stopped": stop}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
