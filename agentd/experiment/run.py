"""Running an experiment: every point and replicate, on either backend, into one table.

Each run is one scenario (the base with the point's changes, the replicate's seed and, in a
bisection, each follower's tested value) whose phases are extended so that its summary
holds what the convergence rule needs (:func:`agentd.experiment.metrics.judged_phases`).

- ``simulate``: :func:`simulate_run` in an :class:`~agentd.experiment.executor.Executor`
  (a process pool over every core by default, or a Dask cluster); bit-for-bit repeatable.
  It runs at the experiment's time scale, as the live backend does (a live run at scale
  ``s`` ticks every ``s / tick_hz`` scenario seconds; its simulation does the same).
- ``live``: :func:`live_run`, a launch through the launcher's Python API
  (:func:`agentd.control.launch.main`) at the experiment's time scale, one at a time (one
  host has one set of ports and two cores; on a Dask cluster each task asks for the
  worker resource ``live = 1``). Each live row carries the launcher's verdict on the host:
  a run where the host did not keep up is marked ``kept_up = false``, never mixed in
  silently, and is not used to move a bisection.

A bisection runs all followers at once (each follower's loop depends on its own tested
value only, as :func:`agentd.sweep.input_delay_margins` does): the two ends, then
``ceil(log2((hi - lo) / tol))`` midpoints.

Every finished run is appended at once to ``runs.jsonl`` in the output directory; an
experiment started again reads it and runs only what is missing, so an interrupted
experiment ends with the same tables as one that ran straight through.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from agentd.experiment.executor import Executor, Serial
from agentd.experiment.metrics import judged_phases, score
from agentd.experiment.spec import Experiment, Point
from mascore.jsonio import dumps
from mascore.progress import Progress

__all__ = ["run_experiment", "simulate_run", "live_run", "ExperimentResult", "run_key"]


# --------------------------------------------------------------------------- the run functions


def simulate_run(doc: dict, base_dir: str | None, gains, time_scale: float) -> dict:
    """One simulated run: the scenario document in, its summary out (a picklable task).

    At ``time_scale`` s the agents tick every ``s / tick_hz`` scenario seconds, as a live
    run at that scale does: the two backends run the same discrete-time system.
    """
    from agentd.simulate import config_from_scenario, simulate
    from scenario import parse_scenario

    scn = parse_scenario(doc, base_dir=Path(base_dir) if base_dir else None)
    res = simulate(scn, gains, config_from_scenario(scn, time_scale=time_scale))
    return {"summary": res.summary, "wall_s": res.wall_s}


def live_run(doc: dict, base_dir: str | None, gains_path: str, run_dir: str,
             time_scale: float) -> dict:
    """One live run through the launcher: its summary, exit code and host verdict."""
    import io

    from agentd.control.launch import main as launch, options
    from scenario import toml

    rd = Path(run_dir)
    rd.mkdir(parents=True, exist_ok=True)
    doc = _absolute_traces(doc, base_dir)
    scn_file = rd.parent / f"{rd.name}.scenario.toml"
    scn_file.write_text(toml.dumps(doc, header="derived by agentd experiment"))
    out = io.StringIO()
    t0 = time.monotonic()
    code = launch(options(scenario=str(scn_file), time_scale=repr(float(time_scale)),
                          viewer="none", run_dir=str(rd), overwrite=True, gains=gains_path,
                          compare=True), out=out)
    wall = time.monotonic() - t0
    if code == 130:          # Ctrl-C reached the launch: the experiment stops too
        raise KeyboardInterrupt
    summary_path = rd / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    host = ((summary or {}).get("verdict") or {}).get("host") or {}
    return {"summary": summary, "wall_s": wall, "exit": code, "kept_up": host.get("kept_up"),
            "log": out.getvalue()[-2000:], "run_dir": str(rd)}


def _absolute_traces(doc: dict, base_dir: str | None) -> dict:
    """Trace files made absolute: the derived file lives in the output directory."""
    if not base_dir:
        return doc
    import copy

    doc = copy.deepcopy(doc)

    def fix(p):
        if isinstance(p, dict):
            if p.get("kind") == "trace" and not Path(p["file"]).is_absolute():
                p["file"] = str((Path(base_dir) / p["file"]).resolve())
            for t in p.get("terms", ()):
                fix(t)

    for lk in doc.get("links", ()):
        fix(lk.get("profile"))
    for f in doc.get("faults", ()):
        fix(f.get("profile"))
    return doc


# --------------------------------------------------------------------------- the jobs


def run_key(point: int, replicate: int, changes: Mapping[str, Any], context: str = "") -> str:
    """The identity of one run in the journal: its point, replicate and every change, and
    the ``context`` (:func:`context_of`): a journal of another description is not reused."""
    return json.dumps([point, replicate, sorted((k, v) for k, v in changes.items()), context],
                      sort_keys=True, default=str)


def context_of(exp: Experiment, backend: str) -> str:
    """A digest of what every run of ``exp`` depends on besides its own changes."""
    import hashlib

    c = exp.criterion
    text = json.dumps({"base": exp.base.document, "sets": exp.sets, "backend": backend,
                       "generate": exp.generate, "time_scale": exp.time_scale,
                       "criterion": [c.window, c.threshold, c.floor, c.relative]},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class _Request:
    key: str
    point: Point
    replicate: int
    step: int
    changes: dict[str, Any]
    tested: dict[int, float] = field(default_factory=dict)   # bisect: follower -> value


def _grid_job(exp: Experiment, point: Point, rep: int, ctx: str):
    yield _Request(run_key(point.index, rep, {}, ctx), point, rep, 0, {})


def _bisect_job(exp: Experiment, point: Point, rep: int, margins: list, ctx: str):
    b = exp.bisect
    ids = exp.base_at(point).ids
    step = 0

    def req(values: dict[int, float], attempt: int = 0):
        nonlocal step
        ch = b.changes(values)
        ctx_a = ctx if not attempt else f"{ctx}#{attempt}"
        r = _Request(run_key(point.index, rep, ch, ctx_a), point, rep, step, ch, dict(values))
        step += 1
        return r

    def ask(values: dict[int, float]):
        """The followers' verdicts at ``values``; a run the host did not keep up with (a
        live run: verdict None) is run again, at most RETRIES times."""
        for attempt in range(1 + RETRIES):
            ok = yield req(values, attempt)
            if all(ok.get(i) is not None for i in ids):
                break
        return ok

    ok_hi = yield from ask({i: b.hi for i in ids})
    ok_lo = yield from ask({i: b.lo for i in ids})
    lo = {i: b.lo for i in ids}
    hi = {i: b.hi for i in ids}
    active = [i for i in ids if ok_lo.get(i) and ok_hi.get(i) is False]
    unusable = {i for i in ids if ok_lo.get(i) is None or ok_hi.get(i) is None}
    while active and max(hi[i] - lo[i] for i in active) > b.tol:
        mid = {i: (0.5 * (lo[i] + hi[i]) if i in active else lo[i]) for i in ids}
        ok = yield from ask(mid)
        for i in list(active):
            v = ok.get(i)
            if v is None:          # the host did not keep up, even when run again
                unusable.add(i)
                active.remove(i)
                continue
            if v:
                lo[i] = mid[i]
            else:
                hi[i] = mid[i]
            if hi[i] - lo[i] <= b.tol:
                active.remove(i)
    for i in ids:
        margins.append({
            "point": point.index, "replicate": rep, **_axis_cols(exp, point), "follower": i,
            "lo": lo[i] if ok_lo.get(i) else math.nan,
            "hi": math.inf if ok_hi.get(i) else (hi[i] if ok_lo.get(i) else b.lo),
            "runs": step, "tol": b.tol, "host_kept_up": i not in unusable})


#: A bisection's run that the host did not keep up with is run again this many times.
RETRIES = 2


def _axis_cols(exp: Experiment, point: Point) -> dict[str, Any]:
    return {a.path: v for a, v in zip(exp.axes, point.values)}


# --------------------------------------------------------------------------- the driver


@dataclass
class ExperimentResult:
    """What :func:`run_experiment` wrote and measured."""

    out_dir: Path
    runs: list[dict]
    margins: list[dict]
    executed: int
    reused: int
    wall_s: float
    files: dict[str, Path]


def _journal(path: Path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:        # a line cut by a kill: run again
            continue
        out[rec["key"]] = rec
    return out


def _scenario_for(exp: Experiment, r: _Request):
    """The run's scenario, with the judged phases: one derivation (one parse)."""
    changes = {**r.point.changes, **r.changes}
    duration = changes.get("runtime.duration", exp.base_at(r.point).runtime.duration)
    phases = judged_phases(exp.base.runtime.phases, float(duration), exp.criterion)
    return exp.scenario_at(r.point, r.replicate, {**r.changes, "runtime.phases": list(phases)})


def run_experiment(exp: Experiment, out_dir: Path, *, backend: str | None = None,
                   executor: Executor | None = None, progress: bool = True,
                   design: Callable | None = None,
                   points: Sequence[int] | None = None) -> ExperimentResult:
    """Run every point and replicate of ``exp``; write the tables into ``out_dir``.

    Parameters
    ----------
    exp : Experiment
    out_dir : Path
        Gets ``runs.jsonl`` (the journal), ``runs.csv`` (one row per run and follower),
        ``margins.csv`` (with a ``[bisect]``: one row per point, replicate and follower)
        and ``experiment.json`` (the description, the environment, the rule).
    backend : str, optional
        ``simulate`` or ``live`` (default: the description's).
    executor : Executor, optional
        Where the simulated runs go (default :class:`Serial`); the live backend runs one at
        a time whatever is given, except on a cluster (worker resource ``live = 1``).
    design : callable, optional
        ``scenario -> Gains`` (default :func:`design.api.design_scenario`, best effort).
    points : sequence of int, optional
        Only these points of the grid (by index, as in the table): a live spot-check of a
        simulated map, whose figure then shows both.
    """
    backend = backend or exp.backend
    executor = executor or Serial()
    out_dir.mkdir(parents=True, exist_ok=True)
    journal_path = out_dir / "runs.jsonl"
    done = _journal(journal_path)
    t0 = time.monotonic()
    gains_cache: dict[str, Any] = {}
    if design is None:
        from design.api import design_scenario

        def design(s):
            return design_scenario(s, best_effort=True, margins=False, warn=lambda m: None,
                                   time_scale=exp.time_scale)

    def gains_for(s):
        if s.hash not in gains_cache:
            g = design(s)
            path = None
            if backend == "live":
                from design.gains import save_gains

                path = out_dir / "gains" / f"{s.hash[:16]}.json"
                path.parent.mkdir(exist_ok=True)
                save_gains(g, path)
            gains_cache[s.hash] = (g, path)
        return gains_cache[s.hash]

    margins: list[dict] = []
    jobs = []
    ctx = context_of(exp, backend)
    grid = exp.points()
    if points is not None:
        bad = sorted(set(points) - set(range(len(grid))))
        if bad:
            from mascore.errors import ConfigError

            raise ConfigError(f"--points: {', '.join(map(str, bad))} not in the grid "
                              f"(points 0 to {len(grid) - 1})")
        grid = [p for p in grid if p.index in set(points)]
    for p in grid:
        for rep in range(exp.replicates):
            jobs.append(_bisect_job(exp, p, rep, margins, ctx) if exp.bisect else
                        _grid_job(exp, p, rep, ctx))
    per_job = (2 + exp.bisect.steps) if exp.bisect else 1
    bar = Progress(f"experiment {exp.name} ({backend})", len(jobs) * per_job,
                   quiet=not progress)
    rows: list[dict] = []
    stats = {"executed": 0, "reused": 0}
    journal = journal_path.open("a")

    def finish(r: _Request, rec: dict) -> dict[int, bool | None]:
        """Rows of one run; the followers' verdicts for a bisection (None: not usable)."""
        scored = rec["scores"]
        verdict: dict[int, bool | None] = {}
        for i, m in sorted(scored.items(), key=lambda kv: int(kv[0])):
            i = int(i)
            usable = backend != "live" or rec.get("kept_up") is not False
            verdict[i] = m["converged"] if usable and m is not None else None
            row = {"point": r.point.index, "replicate": r.replicate, "step": r.step,
                   "seed": rec["seed"], **_axis_cols(exp, r.point)}
            if exp.bisect:
                row["tested"] = r.tested.get(i, math.nan)
            row["follower"] = i
            row.update(m or {})
            row["backend"] = backend
            if backend == "live":
                row["kept_up"] = rec.get("kept_up")
                row["exit"] = rec.get("exit")
            rows.append(row)
        return verdict

    def launch(r: _Request):
        s = _scenario_for(exp, r)
        g, gpath = gains_for(s)
        doc = dict(s.document)
        base_dir = str(s.base_dir) if s.base_dir else None
        if backend == "live":
            rd = out_dir / "live" / f"p{r.point.index:04d}-r{r.replicate}-s{r.step:02d}"
            return s, (live_run, (doc, base_dir, str(gpath), str(rd), exp.time_scale))
        return s, (simulate_run, (doc, base_dir, g, exp.time_scale))

    # Each job has at most one run in flight; up to 2 x workers runs at once, and one
    # live run at a time on this host (a cluster: one per worker holding live = 1).
    width = 1 if backend == "live" and not executor.remote else max(1, 2 * executor.workers)
    resources = {"live": 1} if backend == "live" else None
    queue = list(jobs)
    pending: dict[str, tuple[Any, _Request, Any]] = {}

    def advance(job, answer=None, first=False):
        while True:
            try:
                r = next(job) if first else job.send(answer)
            except StopIteration:
                return
            first = False
            if r.key not in done:
                break
            stats["reused"] += 1
            bar.update(stats["executed"] + stats["reused"])
            answer = finish(r, done[r.key])
        s, (fn, args) = launch(r)
        pending[r.key] = (job, r, s)
        executor.submit(r.key, fn, args, resources)

    try:
        while queue or pending:
            while queue and len(pending) < width:
                advance(queue.pop(0), first=True)
            if not pending:
                continue
            key, out = executor.next_done()
            job, r, s = pending.pop(key)
            summary = out.get("summary")
            rec = {"key": key, "seed": s.seed, "wall_s": out.get("wall_s"),
                   "kept_up": out.get("kept_up"), "exit": out.get("exit"),
                   "scores": ({str(i): m for i, m in score(summary, exp.base.runtime.phases,
                                                           exp.criterion).items()}
                              if summary else {str(i): None for i in s.ids})}
            journal.write(json.dumps(rec, default=_json_default) + "\n")
            journal.flush()
            os.fsync(journal.fileno())
            done[key] = rec
            stats["executed"] += 1
            bar.update(stats["executed"] + stats["reused"])
            advance(job, finish(r, rec))
    finally:
        journal.close()
    bar.done()
    wall = time.monotonic() - t0
    rows.sort(key=lambda r: (r["point"], r["replicate"], r["step"], r["follower"]))
    margins.sort(key=lambda r: (r["point"], r["replicate"], r["follower"]))
    files = {"runs": out_dir / "runs.csv", "experiment": out_dir / "experiment.json"}
    _write_csv(files["runs"], rows)
    if exp.bisect:
        files["margins"] = out_dir / "margins.csv"
        _write_csv(files["margins"], margins)
    files["experiment"].write_text(dumps({
        "format": "mas-experiment-result", "version": 1, "name": exp.name,
        "backend": backend, "description": exp.document,
        "base_scenario": {"name": exp.base.name, "hash": exp.base.hash,
                          "source": str(exp.base.source) if exp.base.source else None},
        "criterion": {"window": exp.criterion.window, "threshold": exp.criterion.threshold,
                      "floor": exp.criterion.floor,
                      "rule": "finite, late <= threshold, and late <= early or late <= floor"},
        "time_scale": exp.time_scale,
        "executor": type(executor).__name__, "workers": executor.workers,
        "runs_executed": stats["executed"], "runs_reused": stats["reused"],
        "wall_s": wall, "environment": _environment(),
    }) + "\n")
    return ExperimentResult(out_dir, rows, margins, stats["executed"], stats["reused"], wall,
                            files)


def _json_default(v):
    if hasattr(v, "item"):
        return v.item()
    return str(v)


def _cell(v: Any) -> Any:
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return "" if v is None else v


def _write_csv(path: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    tmp.replace(path)


def _environment() -> dict:
    from mascore.version import version_line

    return {"python": platform.python_version(), "machine": platform.machine(),
            "cores": os.cpu_count(), "version": version_line("agentd")}
