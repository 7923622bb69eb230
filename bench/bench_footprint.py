"""The paper cluster's footprint, measured from outside, beside its transport floor.

    .venv/bin/python bench/bench_footprint.py [--seconds 40] [--warmup 12]
        [--scenario deploy/scenarios/paper_a.toml] [--no-floor] [--security-overhead]
        [-- RUN_CLUSTER_ARGS...]

The cluster runs in run_cluster.sh's default secure mode (TLS with mutual
authentication, router access control; the independent subscriber below holds a
``probe`` certificate that may only read the link keys); ``-- --insecure``
measures plain TCP instead.  ``--security-overhead`` runs the cluster twice, secure
then insecure, and prints their CPU side by side (no floor run).

Two runs, one after the other, in the same invocation:

1. **The cluster**: ``deploy/run_cluster.sh`` at the defaults (time scale 1, 200 Hz
   ticks, 100 Hz messages, Rerun sink on, viewer none).  After ``--warmup`` scenario
   seconds it samples, for ``--seconds``, the CPU of every process of the run
   (``/proc/<pid>/stat`` of each role's whole process tree: the rerun binary under the
   sink included) and the hypervisor's steal (``/proc/stat``).  An independent
   subscriber (this process, not counted) receives every delayed message the agents
   receive and records its delivered-delay error: receive time minus the time the
   message was due, from the link's profile and semantics (network: ``t_send +
   tau(t_send)``; paper: the first instant ``t`` with ``t - tau(t) >= t_send``).  At the
   end it reads every agent's tick lateness and overruns from its stats file.
2. **The floor**: the same processes' message pattern with no work
   (``bench/floor_cluster.py``): every agent publishes what it publishes, at the same
   rates and sizes, and receives what it receives; the forwarder republishes every
   message at once; the monitor only counts.  The ratio cluster / floor is the figure
   that survives a change of machine.

It prints one table (per process: CPU % of one core; then totals, steal, lateness p99,
overruns, release error p50/p99/max) and the budget verdict (total <= 80 % of a core,
lateness p99 <= 2 ms, overruns <= 0.1 % of ticks, release error p99 <= 2 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

HZ = os.sysconf("SC_CLK_TCK")


def tree(pid: int) -> list[int]:
    """``pid`` and all its descendants."""
    out, todo = [], [pid]
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def cpu_ticks(pid: int) -> int:
    try:
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return int(f[11]) + int(f[12])
    except (OSError, IndexError, ValueError):
        return 0


def steal_counters() -> tuple[int, int]:
    v = [int(x) for x in open("/proc/stat").readline().split()[1:]]
    return v[7], sum(v)


class CpuSampler:
    """CPU of each role's process tree between :meth:`start` and :meth:`stop`."""

    def __init__(self, roles: dict[str, int]) -> None:
        self.roles = roles

    def _snap(self) -> dict[str, dict[int, int]]:
        return {r: {q: cpu_ticks(q) for q in tree(p)} for r, p in self.roles.items()}

    def start(self) -> None:
        self.t0, self.s0, self.a = time.monotonic(), steal_counters(), self._snap()

    def stop(self) -> dict:
        b, s1, dt = self._snap(), steal_counters(), time.monotonic() - self.t0
        out, gone = {}, []
        for r, p in self.roles.items():
            if b[r].get(p, 0) < self.a[r].get(p, 0) or not os.path.exists(f"/proc/{p}"):
                gone.append(r)          # the process ended (a restart): its share is unknown
                out[r] = float("nan")
                continue
            ticks = sum(b[r].get(q, 0) - self.a[r].get(q, 0) for q in b[r] if q in self.a[r])
            ticks += sum(v for q, v in b[r].items() if q not in self.a[r])
            out[r] = 100.0 * ticks / HZ / dt
        steal = 100.0 * (s1[0] - self.s0[0]) / max(1, s1[1] - self.s0[1])
        total = sum(v for v in out.values() if v == v)
        return {"cpu": out, "total": total, "steal": steal, "window_s": dt, "gone": gone}


def read_pids(run_dir: pathlib.Path) -> dict[str, int]:
    out = {}
    f = run_dir / "pids"
    if f.exists():
        for line in f.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2:
                out[parts[0]] = int(parts[1])
    return out


def read_env(run_dir: pathlib.Path) -> dict[str, str]:
    f = run_dir / "run.env"
    return dict(line.split("=", 1) for line in f.read_text().splitlines() if "=" in line) \
        if f.exists() else {}


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise SystemExit(f"bench_footprint: {what} not ready after {timeout:.0f} s")


def percentile(values, q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(values, dtype=float), q)) if len(values) else float("nan")


def run_cluster(args, extra: list[str]) -> dict:
    from benchlib_footprint import DelaySubscriber

    from mascore.security import load_identity

    run_dir = pathlib.Path(tempfile.mkdtemp(prefix="footprint-"))
    total_s = args.warmup + args.seconds + 8.0
    secure = "--insecure" not in extra
    if secure and "--tls-dir" not in extra:
        # the run's certificates made here, with one for the independent subscriber
        run_id = f"fp{os.getpid()}{int(time.time())}"
        subprocess.run([str(pathlib.Path(sys.executable).parent / "agentd"), "certs", args.scenario,
                        "--run-id", run_id, "--tls-dir", str(run_dir / "tls"), "--probe", "probe"],
                       check=True, capture_output=True)
        extra = [*extra, "--tls-dir", str(run_dir / "tls")]
    cmd = [str(ROOT / "deploy" / "run_cluster.sh"), args.scenario, "--duration", f"{total_s:g}",
           "--viewer", "none", "--no-compare", "--run-dir", str(run_dir), *extra]
    log = open(run_dir.parent / f"{run_dir.name}.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for(lambda: "epoch_ns" in read_env(run_dir) or proc.poll() is not None, 600,
                 "the cluster")
        if proc.poll() is not None:
            raise SystemExit(f"bench_footprint: run_cluster.sh exited with {proc.returncode}; "
                             f"log {log.name}")
        env = read_env(run_dir)
        tls = env.get("tls_dir") or None
        sub = DelaySubscriber(args.scenario, env["run_id"], int(env["epoch_ns"]),
                              float(env["time_scale"]), env["connect"],
                              security=load_identity(tls, "probe") if tls else None)
        epoch_s = int(env["epoch_ns"]) * 1e-9
        wait_for(lambda: time.time() > epoch_s + args.warmup, 600, "the warm-up")
        sampler = CpuSampler(read_pids(run_dir))
        sub.reset()
        sampler.start()
        time.sleep(args.seconds)
        cpu = sampler.stop()
        delays = sub.snapshot()
        proc.wait(timeout=total_s + 120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
        try:
            sub.close()
        except NameError:
            pass
    lateness, overruns, ticks = [], 0, 0
    for f in sorted((run_dir / "stats").glob("agent*.json")):
        st = json.loads(f.read_text())
        lateness.append(st["lateness_ms"]["p99"])
        overruns += st["overruns"]
        ticks += st["ticks"]
    out = dict(cpu, secure=secure, lateness_p99_ms=max(lateness) if lateness else float("nan"),
               overruns=overruns, ticks=ticks, delays=delays, run_dir=str(run_dir))
    if not args.keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    return out


def run_floor(args, extra: list[str]) -> dict:
    cmd = [sys.executable, str(ROOT / "bench" / "floor_cluster.py"), args.scenario,
           "--seconds", f"{args.seconds:g}", "--warmup", "3", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=args.seconds + 180)
    if r.returncode != 0:
        raise SystemExit(f"bench_footprint: the floor failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def security_overhead(args) -> int:
    """The cluster secure, then insecure (same options): CPU per process side by side."""
    extra = [a for a in args.extra if a != "--insecure"]
    sec = run_cluster(args, extra)
    ins = run_cluster(args, [*extra, "--insecure"])
    roles = sorted(sec["cpu"], key=lambda r: (not r.startswith("agent"), r))
    print(f"security overhead: {pathlib.Path(args.scenario).name}, {args.seconds:g} s window "
          f"after {args.warmup:g} s; steal {sec['steal']:.1f} % / {ins['steal']:.1f} %")
    print(f"{'process':10} {'secure %':>9} {'insecure %':>11} {'difference':>11}")
    for r in roles:
        a, b = sec["cpu"][r], ins["cpu"].get(r, float("nan"))
        print(f"{r:10} {a:9.1f} {b:11.1f} {a - b:+11.1f}")
    print(f"{'total':10} {sec['total']:9.1f} {ins['total']:11.1f} {sec['total'] - ins['total']:+11.1f}"
          f"  ({100 * (sec['total'] / ins['total'] - 1):+.1f} %)")
    for name, r in (("secure", sec), ("insecure", ins)):
        d = r["delays"]
        print(f"{name:9} lateness p99 {r['lateness_p99_ms']:.2f} ms, overruns {r['overruns']} of "
              f"{r['ticks']}; release error p50 {d['p50_ms']:.2f} ms p99 {d['p99_ms']:.2f} ms "
              f"({d['count']} messages)")
    print(json.dumps({"secure": {k: v for k, v in sec.items() if k != "delays"},
                      "insecure": {k: v for k, v in ins.items() if k != "delays"},
                      "delays": {"secure": sec["delays"], "insecure": ins["delays"]}}))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "paper_a.toml"))
    ap.add_argument("--seconds", type=float, default=40.0, help="measured window (wall s)")
    ap.add_argument("--warmup", type=float, default=12.0, help="scenario s before it")
    ap.add_argument("--no-floor", action="store_true")
    ap.add_argument("--keep", action="store_true", help="keep the run directory")
    ap.add_argument("--security-overhead", action="store_true",
                    help="run secure then insecure; print the CPU of both side by side")
    ap.add_argument("extra", nargs="*", help="more run_cluster.sh options (after --)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "bench"))

    if args.security_overhead:
        return security_overhead(args)
    live = run_cluster(args, args.extra)
    floor = None if args.no_floor else run_floor(args, [])

    roles = sorted(live["cpu"], key=lambda r: (not r.startswith("agent"), r))
    print(f"footprint: {pathlib.Path(args.scenario).name}, {args.seconds:g} s window after "
          f"{args.warmup:g} s, steal {live['steal']:.1f} %"
          + (f" (floor run: {floor['steal']:.1f} %)" if floor else ""))
    print(f"{'process':10} {'cluster %':>10} {'floor %':>9}")
    for r in roles:
        f = floor["cpu"].get(r) if floor else None
        print(f"{r:10} {live['cpu'][r]:10.1f} {'' if f is None else f'{f:9.1f}'}")
    print(f"{'total':10} {live['total']:10.1f} {'' if not floor else format(floor['total'], '9.1f')}")
    if floor:
        print(f"ratio cluster / floor: {live['total'] / floor['total']:.2f}")
    d = live["delays"]
    print(f"tick lateness p99 (worst agent): {live['lateness_p99_ms']:.2f} ms; overruns "
          f"{live['overruns']} of {live['ticks']} ticks ({100 * live['overruns'] / max(1, live['ticks']):.3f} %)")
    print(f"release error at the receiver ({d['count']} messages): p50 {d['p50_ms']:.2f} ms, "
          f"p99 {d['p99_ms']:.2f} ms, max {d['max_ms']:.2f} ms; early {d['early']}, "
          f"not the due sample {d['wrong']}")
    fl = (floor or {}).get("delivery_floor", {})
    if fl.get("count"):
        print(f"  its floor, the bare transport's bundles sent exactly on the grid "
              f"({fl['count']} messages): p50 {fl['p50_ms']:.2f} ms, p99 {fl['p99_ms']:.2f} ms, "
              f"max {fl['max_ms']:.2f} ms; ratio p99 {d['p99_ms'] / fl['p99_ms']:.2f}")
    ok = {
        "total CPU <= 80 % of one core": live["total"] <= 80.0,
        "tick lateness p99 <= 2 ms": live["lateness_p99_ms"] <= 2.0,
        "overruns <= 0.1 % of ticks": live["overruns"] <= 0.001 * max(1, live["ticks"]),
        "release error p99 <= 2 ms": d["p99_ms"] <= 2.0,
    }
    for k, v in ok.items():
        print(f"  {'met' if v else 'MISSED'}: {k}")
    print(json.dumps({"cluster": {k: v for k, v in live.items() if k != "delays"},
                      "delays": d, "floor": floor}))
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
