#!/usr/bin/env python3
"""Benchmark of the design toolchain; prints its figures (copy them into docs/design.md).

    .venv/bin/python bench/bench_design.py [--repeat 3] [--skip-bound] [--followers 1000]
    .venv/bin/python bench/bench_design.py --alg2-study

Measures:
1. import times (design CLI path, clarabel, cvxpy) in fresh interpreters;
2. LMI solve time per paper plant type (Algorithm 1, tau_bar = 0.9), for the
   direct Clarabel backend and the cvxpy reference model;
3. ``design gains deploy/scenarios/paper_a.toml`` end to end as a subprocess
   (target < 3 s wall, imports included);
4. ``design bound deploy/scenarios/paper_a.toml`` as a subprocess (target < 20 s);
5. 1,000 followers of 10 plant types, designed in process (showing 10 LMI solves)
   and with ``design gains`` as a subprocess on a generated TOML (target < 15 s);
   ``--followers N`` sizes it (the targets are for 1,000; a small N is a quick check).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = ROOT / ".venv" / "bin" / "python"
DESIGN = ROOT / ".venv" / "bin" / "design"
sys.path.insert(0, str(ROOT))


def _wall(cmd: list[str], repeat: int) -> tuple[float, float, int, float]:
    """Best and median wall time, exit code, and the best CPU time (user + sys) of
    the child: on a loaded machine the CPU time is the fairer figure."""
    import resource

    ts, cpus, rc = [], [], 0
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        ts.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
        rc = p.returncode
        if rc != 0:
            print(p.stderr, file=sys.stderr)
    return min(ts), statistics.median(ts), rc, min(cpus)


def _import_time(mod: str, repeat: int) -> float:
    code = f"import time; t=time.perf_counter(); import {mod}; print(time.perf_counter()-t)"
    vals = []
    for _ in range(repeat):
        p = subprocess.run([str(PY), "-c", code], capture_output=True, text=True, cwd=ROOT)
        vals.append(float(p.stdout.strip()))
    return min(vals)


def _plants():
    import numpy as np

    A1 = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -2.0]])
    B1 = np.array([[0], [0], [2.0]])
    A2 = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    B2 = np.vstack([np.zeros((2, 2)), np.eye(2)])
    A3 = np.zeros((6, 6))
    A3[:3, 3:] = np.eye(3)
    A3[3, 2], A3[4, 2] = -0.2003, 0.2003
    A3[3, 3] = A3[4, 4] = -0.2003
    A3[5, 5] = -1.6129
    B3 = np.array([[0, 0, 0, 0.9441, 0.9441, -28.7097], [0, 0, 0, 0.9441, 0.9441, 28.7097]]).T
    return {"agents 1,4 (3x1)": (A1, B1), "agent 2 (4x2)": (A2, B2), "agent 3 (6x2)": (A3, B3)}


def _fmt_m(rows):
    return "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in r) + "]" for r in rows) + "]"


def big_scenario_toml(n_followers: int = 1000, types: int = 10) -> str:
    """A scenario with ``n_followers`` followers of ``types`` platoon plants
    (pole ``-a``, ``a = 0.5 .. 5``), a chain-plus-shortcut graph, constant delays."""
    lines = ['format = "mas-scenario"', "version = 1", f'name = "bench-{n_followers}"',
             'mode = "heterogeneous"', "seed = 1", "",
             "[leader]", "A = [[0.0, 1.0], [0.0, -1.0]]", "C = [[1.0, 0.0], [0.0, 1.0]]",
             "x0 = [1.0, 0.5]", ""]
    for i in range(1, n_followers + 1):
        a = 0.5 * (1 + (i - 1) % types)
        lines += ["[[followers]]", f"id = {i}",
                  f"A = {_fmt_m([[0, 1, 0], [0, 0, 1], [0, 0, -a]])}",
                  f"B = {_fmt_m([[0], [0], [a]])}",
                  "C = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]", "x0 = [0.0, 0.0, 0.0]", ""]
    edges = [(0, 1)] + [(i - 1, i) for i in range(2, n_followers + 1)] + \
        [(i - 2, i) for i in range(3, n_followers + 1, 7)]
    lines += ["[graph]", "edges = ["]
    lines += [f"  {{ src = {s}, dst = {d}, weight = 1.0 }}," for s, d in edges]
    lines += ["]", ""]
    for s, d in edges:
        lines += ["[[links]]", 'kind = "obs"', f"src = {s}", f"dst = {d}",
                  'profile = { kind = "constant", value = 0.5 }', ""]
    for i in range(1, n_followers + 1):
        lines += ["[[links]]", 'kind = "act"', f"src = {i}", f"dst = {i}",
                  'profile = { kind = "constant", value = 0.5 }', ""]
    lines += ["[design]", "algorithm = 1", "tau_bar = 0.9", "tau_hat = 0.8", "delta = 0.1",
              "varepsilon = 0.3", "", "[observer]", "epsilon = 0.3", ""]
    return "\n".join(lines)


def alg2_study() -> int:
    """The paper's Algorithm 2 claim, reproduced honestly: at each tau_bar, the gain
    from Algorithm 1 and Algorithm 2 (chi = 1e5, 2.5e5), certified if possible and
    otherwise best effort (flagged UNCERTIFIED with t), beside the exact
    constant-delay margin that gain actually has."""
    from design.exceptions import InfeasibleError, SolverError
    from design.lmi import LmiParams, SolverOptions, solve_lmi
    from design.margin import delay_margin

    print("Algorithm 1 vs 2 per plant: status, max eig(Phi_2) at gamma = 1, exact margin")
    print(f"   {'plant':<18s} {'tau_bar':>7s} {'alg':>4s} {'chi':>8s} {'status':<12s} "
          f"{'maxeig@g=1':>10s} {'bound':>9s} {'margin':>8s}  K (first row)")
    for name, (A, B) in _plants().items():
        for tb in (0.9, 1.5, 2.4, 5.5, 5.6):
            for alg, chi in ((1, None), (2, 1e5), (2, 2.5e5)):
                prm = LmiParams(tb, 0.8, 0.1, 0.3, alg, chi)
                try:
                    r = solve_lmi(A, B, prm)
                except (InfeasibleError, SolverError):
                    r = solve_lmi(A, B, prm, SolverOptions(best_effort=True, radius=1e4))
                c = r.certificate
                m = delay_margin(A, B @ r.K)
                k = " ".join(f"{x:+.4f}" for x in r.K[0])
                print(f"   {name:<18s} {tb:7.2f} {alg:4d} {chi or 0:8.0e} {c.status:<12s} "
                      f"{c.max_eig_phi2_unit_gamma:10.3g} {c.bound:9.3g} {m.tau:8.3f}  [{k}]")
    return 0


def main(repeat: int = 3, skip_bound: bool = False, followers: int = 1000) -> int:
    print(f"design benchmark  ({os.cpu_count()} cores; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} at start)")
    print("\n1. import times (fresh interpreter, best of %d)" % repeat)
    for mod in ("design.cli", "design.api", "design.lmi", "clarabel", "cvxpy"):
        print(f"   import {mod:<12s} {_import_time(mod, repeat):7.3f} s")

    print("\n2. LMI solve time per plant type (Algorithm 1, tau_bar 0.9; median of %d, "
          "after one warm-up)" % max(repeat, 3))
    from design.lmi import LmiParams, SolverOptions, solve_lmi

    prm = LmiParams(0.9, 0.8, 0.1, 0.3)
    print(f"   {'plant':<18s} {'direct/Clarabel':>16s} {'cvxpy/Clarabel':>15s}  status")
    for name, (A, B) in _plants().items():
        row = []
        for be in ("direct", "cvxpy"):
            solve_lmi(A, B, prm, SolverOptions(backend=be))
            ts = []
            for _ in range(max(repeat, 3)):
                r = solve_lmi(A, B, prm, SolverOptions(backend=be))
                ts.append(r.solve_time)
            row.append(statistics.median(ts))
        print(f"   {name:<18s} {row[0]:14.3f} s {row[1]:13.3f} s  {r.certificate.status}")

    print("\n3. design gains deploy/scenarios/paper_a.toml (subprocess, imports included)")
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "g.json"
        best, med, rc, cpu = _wall([str(DESIGN), "gains", "deploy/scenarios/paper_a.toml", "-o",
                                    str(out)], repeat)
        print(f"   wall: best {best:.2f} s, median {med:.2f} s (target < 3 s); CPU {cpu:.2f} s; "
              f"exit {rc}")

        if not skip_bound:
            print("\n4. design bound deploy/scenarios/paper_a.toml (subprocess)")
            best, med, rc, cpu = _wall([str(DESIGN), "bound", "deploy/scenarios/paper_a.toml"],
                                       1 if repeat < 2 else 2)
            print(f"   wall: best {best:.2f} s, median {med:.2f} s (target < 20 s); "
                  f"CPU {cpu:.2f} s; exit {rc}")

        types = min(10, followers)
        print(f"\n5. {followers:,} followers of {types} plant types")
        toml = Path(td) / "big.toml"
        toml.write_text(big_scenario_toml(followers, types))
        from design.api import design_scenario
        from scenario import load_scenario

        t0 = time.perf_counter()
        scn = load_scenario(toml)
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        g = design_scenario(scn, warn=lambda m: None)
        t_design = time.perf_counter() - t0
        r = g.report
        print(f"   in process: load {t_load:.2f} s, design {t_design:.2f} s; "
              f"{r.followers} followers, {r.plant_types} plant types, {r.lmi_solves} LMI solves "
              f"(sum of solve times {sum(r.solve_seconds.values()):.2f} s), "
              f"all certified: {g.all_certified}")
        best, med, rc, cpu = _wall([str(DESIGN), "gains", str(toml), "-o", str(out)], 1)
        print(f"   design gains (subprocess): wall {best:.2f} s (target < 15 s), CPU {cpu:.2f} s, "
              f"exit {rc}, "
              f"file {out.stat().st_size / 1e6:.1f} MB" if out.exists() else
              f"   design gains failed (exit {rc})")
    print(f"\nload average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-bound", action="store_true")
    ap.add_argument("--followers", type=int, default=1000,
                    help="followers of step 5's generated scenario (default 1000)")
    ap.add_argument("--alg2-study", action="store_true",
                    help="print the Algorithm 1 vs 2 table (certified / best effort / margin)")
    a = ap.parse_args()
    if a.followers < 1:
        ap.error(f"--followers: must be >= 1, got {a.followers}")
    sys.exit(alg2_study() if a.alg2_study else main(a.repeat, a.skip_bound, a.followers))
