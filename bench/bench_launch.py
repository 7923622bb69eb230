"""Launch time: from the command to the run's epoch, for deploy/run_cluster.sh.

    python bench/bench_launch.py [--runs 3] [--other ROOT] [-- run_cluster options]

Each run starts ``deploy/run_cluster.sh`` (paper scenario (a), time scale 20, 20 s of
scenario, ``--viewer none --no-compare``, secure mode) and measures the wall time from the
command's start to the epoch it fixed (``run.env``: the start barrier passed, netem
started), and to the banner's last line (``Ctrl-C stops everything.``).  The gains are
computed once beforehand, so every run starts warm.

``--other ROOT`` times another checkout's ``deploy/run_cluster.sh`` the same way,
interleaved with this one's (run by run, so that the host's load affects both alike), with
this checkout's virtual environment (``MAS_VENV``): the same node processes, only the
launchers differ.  The table prints the median and the worst of each.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one(root: Path, extra: list[str], venv: Path) -> tuple[float, float]:
    """(launch -> epoch, launch -> banner) in wall seconds, for one run."""
    with tempfile.TemporaryDirectory(prefix="bench_launch_") as tmp:
        run_dir = Path(tmp) / "run"
        log = Path(tmp) / "out.txt"
        ports = [str(_port()) for _ in range(3)]
        cmd = [str(root / "deploy" / "run_cluster.sh"), "--time-scale", "20", "--duration", "20",
               "--viewer", "none", "--no-compare", "--run-dir", str(run_dir),
               "--router-port", ports[0], "--grpc-port", ports[1], "--web-port", ports[2],
               *extra]
        t0 = time.time_ns()
        with log.open("w") as f:
            p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env={**os.environ,
                                                                "MAS_VENV": str(venv)})
        banner = None
        while p.poll() is None:
            if banner is None and "Ctrl-C stops everything." in log.read_text():
                banner = time.time_ns()
            time.sleep(0.01)
        if p.returncode != 0:
            raise SystemExit(f"bench_launch: {cmd[0]} exited {p.returncode}:\n"
                             f"{log.read_text()[-3000:]}")
        env = dict(line.split("=", 1) for line in (run_dir / "run.env").read_text().split("\n")
                   if "=" in line)
        epoch = int(env["epoch_ns"])
        return (epoch - t0) * 1e-9, ((banner or time.time_ns()) - t0) * 1e-9


def main(runs: int, other: Path | None, extra: list[str]) -> int:
    venv = Path(os.environ.get("MAS_VENV", ROOT / ".venv"))
    subprocess.run([str(venv / "bin" / "design"), "gains", str(ROOT / "deploy" / "scenarios" /
                    "paper_a.toml"), "-o", str(ROOT / "runs" / "gains" / "paper_a.json")],
                   check=True, stdout=subprocess.DEVNULL)
    trees = {"this checkout": ROOT, **({f"other ({other})": other} if other else {})}
    res: dict[str, list[tuple[float, float]]] = {k: [] for k in trees}
    for k in range(runs):
        for name, root in trees.items():
            res[name].append(one(root, extra, venv))
            print(f"run {k + 1}/{runs} {name}: epoch {res[name][-1][0]:.2f} s, banner "
                  f"{res[name][-1][1]:.2f} s", file=sys.stderr, flush=True)
    print(f"launch time, {runs} runs each, paper_a at time scale 20, warm gains, "
          f"{os.cpu_count()} cores")
    print("| launcher | command -> epoch, median | worst | command -> banner, median | worst |")
    print("|---|---|---|---|---|")
    for name, xs in res.items():
        e, b = [x[0] for x in xs], [x[1] for x in xs]
        print(f"| {name} | {statistics.median(e):.2f} s | {max(e):.2f} s | "
              f"{statistics.median(b):.2f} s | {max(b):.2f} s |")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--other", type=Path, help="another checkout's root to time alongside")
    ap.add_argument("extra", nargs="*", help="more run_cluster.sh options (after --)")
    a = ap.parse_args()
    sys.exit(main(a.runs, a.other, a.extra))
