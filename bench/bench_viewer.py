"""The live view's lag: a run with the Rerun web viewer open in headless Chromium.

    python bench/bench_viewer.py [--time-scale 1] [--duration 400] [--every 2]
                                 [--json FILE] [--screens DIR] [-- run_cluster options]

Starts ``deploy/run_cluster.sh --viewer web --no-compare`` on the paper's scenario (a),
opens the printed URL in headless Chromium (Debian's ``chromium``, or ``MAS_CHROMIUM``)
as soon as the run's epoch is set, and every ``--every`` wall seconds reads the viewer's
time cursor from the page (tests/deploy/viewer_lag.py): the lag is the run's scenario
time minus the newest scenario time the viewer draws.  Prints the lag's p50, p90 and max
per quarter of the run and over the whole run, the viewer's frame rate and its longest
frame, the recording's size, and the CPU of the browser and of the sink beside the run.
``--screens DIR`` keeps a screenshot at each quarter.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "deploy"))

from chromium import Chromium, find_chromium  # noqa: E402
from viewer_lag import as_rows, sample, summarize  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pids: list[int]) -> float:
    tot = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
            tot += (int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])) / os.sysconf("SC_CLK_TCK")
        except OSError:
            pass
    return tot


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


def _wait(pred, timeout: float, what: str, proc: subprocess.Popen, log: Path):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        if proc.poll() is not None:
            raise SystemExit(f"bench_viewer: run_cluster.sh exited {proc.returncode} before "
                             f"{what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.1)
    raise SystemExit(f"bench_viewer: timed out after {timeout:.0f} s waiting for {what}")


def measure(scale: float, duration: float, every: float, run_dir: Path, log: Path,
            extra: list[str], screens: Path | None = None, width: int = 1024,
            height: int = 640) -> dict:
    """One run with the web viewer open; the samples and their summary."""
    exe = find_chromium()
    if exe is None:
        raise SystemExit("bench_viewer: no chromium (apt-get install -y chromium, or "
                         "MAS_CHROMIUM=PATH)")
    rp, gp, wp = _port(), _port(), _port()
    cmd = [str(ROOT / "deploy" / "run_cluster.sh"), "--time-scale", f"{scale:g}",
           "--duration", f"{duration:g}", "--viewer", "web", "--no-compare", "--run-dir",
           str(run_dir), "--router-port", str(rp), "--grpc-port", str(gp), "--web-port",
           str(wp), *extra]
    with log.open("w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    samples = []
    try:
        def url():
            for line in log.read_text().splitlines():
                if line.strip().startswith("web viewer") and "http" in line:
                    return line.split()[-1]
            return None
        u = _wait(url, 240, "the web viewer's URL", proc, log)
        epoch_f = run_dir / "epoch"
        epoch_ns = _wait(lambda: epoch_f.exists() and epoch_f.read_text().strip()
                         and int(epoch_f.read_text().strip()), 240, "the epoch", proc, log)

        def sink() -> list[int]:
            f = run_dir / "pids"
            return [int(ln.split()[1]) for ln in f.read_text().splitlines()
                    if ln.split()[:1] == ["viewer"]] if f.exists() else []
        with Chromium(exe, width, height, log=run_dir.parent / "chromium.log") as b:
            b.open(u)
            quarters = [duration * k / 4 for k in (1, 2, 3, 4)]

            def cpu():
                return (_cpu_s(_tree(b.proc.pid)), _cpu_s([p for s in sink() for p in _tree(s)]),
                        time.monotonic())
            cpu0 = cpu1 = cpu()
            while proc.poll() is None:
                t_next = time.monotonic() + every
                s = sample(b, epoch_ns, scale)
                samples.append(s)
                if s.now <= duration:       # the sink's processes still run
                    cpu1 = cpu()
                if screens is not None and quarters and s.now >= quarters[0] - every * scale:
                    screens.mkdir(parents=True, exist_ok=True)
                    (screens / f"t{quarters.pop(0):05.0f}.png").write_bytes(b.screenshot())
                if s.now > duration + 5 * scale:
                    break
                time.sleep(max(0.0, t_next - time.monotonic()))
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 15)
            proc.wait(60)
    wall = cpu1[2] - cpu0[2]
    rrd = run_dir / "recording.rrd"
    out = {"time_scale": scale, "duration": duration, "every": every, "rc": proc.returncode,
           "whole": summarize(samples, 0.0),
           "quarters": [summarize([s for s in samples if a <= s.now < a + duration / 4])
                        for a in (0, duration / 4, duration / 2, 3 * duration / 4)],
           "browser_cpu": (cpu1[0] - cpu0[0]) / wall if wall > 0 else None,
           "sink_cpu": (cpu1[1] - cpu0[1]) / wall if wall > 0 else None,
           "recording_bytes": rrd.stat().st_size if rrd.exists() else None,
           "samples": as_rows(samples)}
    return out


def _fmt(x, spec=".2f"):
    return "-" if x is None else format(x, spec)


def report(res: dict) -> str:
    lines = [f"time scale {res['time_scale']:g}, {res['duration']:g} s of scenario, "
             f"a sample every {res['every']:g} s (run_cluster.sh exit {res['rc']})",
             "| part of the run (scenario s) | samples | lag p50 (s) | p90 | max | fps | "
             "longest frame (ms) |", "|---|---|---|---|---|---|---|"]
    d = res["duration"]
    parts = [(f"{a:g}-{a + d / 4:g}", q) for a, q in zip((0, d / 4, d / 2, 3 * d / 4),
                                                           res["quarters"])]
    for name, q in (*parts, ("whole run", res["whole"])):
        lines.append(f"| {name} | {q['with_data']}/{q['samples']} | {_fmt(q['lag_p50'])} | "
                     f"{_fmt(q['lag_p90'])} | {_fmt(q['lag_max'])} | "
                     f"{_fmt(q.get('fps'), '.1f')} | {_fmt(q.get('frame_gap_max_ms'), '.0f')} |")
    rb = res["recording_bytes"]
    lines.append(f"browser CPU {_fmt(res['browser_cpu'] and 100 * res['browser_cpu'], '.0f')} %"
                 f" of a core, sink {_fmt(res['sink_cpu'] and 100 * res['sink_cpu'], '.0f')} %;"
                 f" recording {_fmt(rb and rb / 1e6, '.1f')} MB"
                 f" ({_fmt(rb and rb / 1e3 / res['duration'] * res['time_scale'], '.0f')}"
                 " kB per wall second)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=400.0, help="scenario seconds")
    ap.add_argument("--every", type=float, default=2.0, help="wall seconds between samples")
    ap.add_argument("--json", type=Path, help="write the samples and the summary here")
    ap.add_argument("--screens", type=Path, help="keep a screenshot per quarter here")
    ap.add_argument("extra", nargs="*", help="more run_cluster.sh options (after --)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_viewer_") as tmp:
        res = measure(a.time_scale, a.duration, a.every, Path(tmp) / "run",
                      Path(tmp) / "run_cluster.out", a.extra, a.screens)
    print(report(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0 if res["rc"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
