"""Experiments: sweeps, maps and margins of one scenario, simulated and live (docs/experiments.md).

``agentd experiment EXP.toml`` runs an experiment description (:mod:`.spec`) on the
``simulate`` or the ``live`` backend (:mod:`.run`), through one executor seam
(:mod:`.executor`: this process, a process pool, or a Dask cluster), scores each run from
its summary by one rule (:mod:`.metrics`) and draws its figure (:mod:`.figure`).
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["main"]


def main(path: str | Path, *, backend: str | None = None, out: str | Path | None = None,
         workers: int | None = None, scheduler: str | None = None,
         time_scale: float | None = None, figure: bool = True, progress: bool = True,
         points: list[int] | None = None) -> int:
    """Run the experiment at ``path``; print where its tables and figure are. Exit code."""
    import dataclasses

    from agentd.experiment.executor import DaskCluster, LocalPool, Serial
    from agentd.experiment.figure import draw
    from agentd.experiment.run import run_experiment
    from agentd.experiment.spec import BACKENDS, load_experiment
    from mascore.errors import ConfigError

    exp = load_experiment(path)
    if time_scale is not None:
        if not time_scale >= 1.0:
            raise ConfigError(f"--time-scale: must be >= 1, got {time_scale}")
        exp = dataclasses.replace(exp, time_scale=float(time_scale))
    backend = backend or exp.backend
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    out_dir = Path(out) if out else Path("experiments") / exp.name / backend
    if scheduler:
        executor = DaskCluster(scheduler)
    elif backend == "live" or workers == 1:
        executor = Serial()
    else:
        executor = LocalPool(workers)
    with executor:
        res = run_experiment(exp, out_dir, backend=backend, executor=executor,
                             progress=progress, points=points)
    print(f"experiment {exp.name} ({backend}): {res.executed} runs executed, {res.reused} "
          f"taken from {out_dir / 'runs.jsonl'}, {res.wall_s:.1f} s wall, "
          f"{executor.workers} worker(s)")
    for name, p in res.files.items():
        print(f"  {name}: {p}")
    if figure:
        gains = None
        if exp.bisect is not None:
            from design.api import design_scenario

            gains = design_scenario(exp.base, best_effort=True, margins=True,
                                    warn=lambda m: None)
        print(f"  figure: {draw(exp, out_dir, gains)}")
    if res.margins:
        print("  margins (largest value that converged, per follower):")
        for m in res.margins:
            print(f"    point {m['point']} replicate {m['replicate']} follower {m['follower']}: "
                  f"{m['lo']:.4g} (diverged at {m['hi']:.4g})")
    live_bad = [r for r in res.runs if r.get("kept_up") is False]
    if live_bad:
        print(f"  {len({(r['point'], r['step']) for r in live_bad})} live run(s) where the "
              "host did not keep up: marked kept_up = false, not used to move a bisection",
              file=sys.stderr)
    return 0
