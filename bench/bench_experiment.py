"""The simulate backend's speed-up: one experiment on 1 worker, then on every core.

    python bench/bench_experiment.py [--points 16] [--duration 100] [--workers 2] [--repeat 2]

The experiment is paper scenario (a) shortened to ``--duration`` scenario seconds, with
``--points`` values of the input delay's offset (one simulation each). It runs twice in
this invocation, on a pool of 1 worker and of ``--workers`` (default: every core), into
fresh directories, ``--repeat`` times alternately (1, N, 1, N, ...); the bench prints the
best wall time of each, their ratio and whether the tables are identical (they must be:
the runs are deterministic). The runs' own CPU time
(summed over the workers) is printed too: on a host with steal, the ratio falls below the
number of cores even with perfect scaling, and the CPU line shows why.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agentd.experiment.executor import LocalPool, cores  # noqa: E402
from agentd.experiment.run import run_experiment  # noqa: E402
from agentd.experiment.spec import parse_experiment  # noqa: E402


def experiment(points: int, duration: float):
    offsets = [round(0.5 + 0.25 * k, 3) for k in range(points)]
    return parse_experiment({
        "format": "mas-experiment", "version": 1, "name": "bench",
        "scenario": str(ROOT / "deploy" / "scenarios" / "paper_a.toml"),
        "set": {"runtime.duration": float(duration),
                "runtime.phases": [0.0, duration / 2, float(duration)]},
        "unset": ["followers[*].disturbance"],
        "axes": [{"path": "links[kind=act].profile.offset", "values": offsets}],
        "criterion": {"window": duration / 2}})


def timed(exp, workers: int, out: Path) -> tuple[float, float, bytes]:
    c0 = os.times()
    t0 = time.perf_counter()
    with LocalPool(workers) as pool:
        res = run_experiment(exp, out, executor=pool, progress=False)
    wall = time.perf_counter() - t0
    c1 = os.times()
    cpu = (c1.children_user + c1.children_system) - (c0.children_user + c0.children_system)
    return wall, cpu, res.files["runs"].read_bytes()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--workers", type=int, default=cores())
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    exp = experiment(a.points, a.duration)
    ones, manys = [], []
    with tempfile.TemporaryDirectory(prefix="bench_experiment_") as tmp:
        for k in range(max(1, a.repeat)):
            ones.append(timed(exp, 1, Path(tmp) / f"one{k}"))
            manys.append(timed(exp, a.workers, Path(tmp) / f"many{k}"))
    one, many = min(ones), min(manys)
    if len({t[2] for t in ones + manys}) != 1:
        one = (one[0], one[1], b"differ")
    ratio = one[0] / many[0]
    print(f"experiment: {a.points} simulations of {a.duration:g} s (paper (a))")
    print(f"1 worker:  {one[0]:.2f} s wall, {one[1]:.2f} s CPU of the workers")
    print(f"{a.workers} workers: {many[0]:.2f} s wall, {many[1]:.2f} s CPU of the workers")
    print(f"speed-up: {ratio:.2f}x on {a.workers} workers; tables identical: "
          f"{one[2] == many[2]}")
    print(json.dumps({"points": a.points, "duration": a.duration, "workers": a.workers,
                      "wall_1": one[0], "wall_n": many[0], "cpu_1": one[1], "cpu_n": many[1],
                      "speedup": ratio, "identical": one[2] == many[2]}))
    return 0 if one[2] == many[2] else 1


if __name__ == "__main__":
    sys.exit(main())
