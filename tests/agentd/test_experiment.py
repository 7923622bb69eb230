"""Experiments: the description's checks, the executors' agreement, resuming, the bisection
against agentd.sweep's, and one live run through the launcher."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agentd.experiment.executor import LocalPool, Serial
from agentd.experiment.run import run_experiment
from agentd.experiment.spec import load_experiment, parse_experiment
from mascore.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
EXP = ROOT / "deploy" / "experiments"
SMOKE = EXP / "smoke.toml"
AGENTD = Path(sys.executable).parent / "agentd"


def _doc(**changes):
    d = {"format": "mas-experiment", "version": 1, "name": "t",
         "scenario": str(ROOT / "deploy/scenarios/paper_a.toml"),
         "set": {"runtime.duration": 30.0, "runtime.phases": [0.0, 15.0, 30.0]},
         "axes": [{"path": "links[kind=act].profile.offset", "values": [0.5, 1.0]}],
         "criterion": {"window": 10.0}}
    d.update(changes)
    return d


@pytest.mark.parametrize("changes, message", [
    ({"axes": [{"path": "links[kind=act].profile.ofset", "values": [1.0]}]},
     r"^axes\[0\]\.path: links\[kind=act\]\.profile\.ofset: links\[6\]\.profile\.ofset is "
     r"not a field of the scenario"),
    ({"axes": [{"path": "design.tau_bar", "range": {"start": 1.0, "stop": 1.0, "count": 3}}]},
     r"^axes\[0\]\.range: empty \(start == stop with count 3\)$"),
    ({"axes": [{"path": "links[kind=loss].profile.amp", "values": [1.0]}]},
     r"^axes\[0\]\.path: .*matches no element$"),
    ({"axes": [{"path": "faults[0].at", "values": [1.0]}]},
     r"^axes\[0\]\.path: faults\[0\]\.at: faults is absent or not a list$"),
    ({"axes": [{"path": "design.tau_bar", "values": []}]},
     r"^axes\[0\]\.values: must be a non-empty array"),
    ({"axes": [{"path": "design.tau_bar"}]}, r"^axes\[0\]: give either values or range$"),
    ({"axes": [{"path": "runtime.duration", "values": [30.0, -1.0]}]},
     r"^axes\[0\]\.path: runtime\.duration: must be > 0, got -1\.0$"),
    ({"axes": []}, r"^axes: an experiment needs at least one axis or a \[bisect\]$"),
    ({"colour": 1}, r"^colour: unknown key"),
    ({"set": {"design.taubar": 1.0}}, r"^set: design\.taubar: design\.taubar is not a field"),
    ({"bisect": {"path": "links[act/1/1].profile.offset", "lo": 0.0, "hi": 1.0, "tol": 0.1}},
     r"^bisect\.path: must name the follower with \{i\}"),
    ({"bisect": {"path": "links[act/{i}/{i}].profile.offset", "lo": 1.0, "hi": 1.0,
                 "tol": 0.1}}, r"^bisect\.hi: must be > lo"),
    ({"criterion": {"window": 100.0}}, r"^criterion\.window: 100 s is longer than the run"),
    ({"scenario": "nope.toml"}, r"^scenario: .*cannot read"),
])
def test_a_bad_description_is_one_line_naming_the_field(changes, message):
    with pytest.raises(ConfigError, match=message) as e:
        parse_experiment(_doc(**changes))
    assert "\n" not in str(e.value)


def test_the_command_refuses_a_bad_description_with_exit_2(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(SMOKE.read_text().replace("profile.offset", "profile.ofset")
                 .replace('"../scenarios/', f'"{ROOT}/deploy/scenarios/'))
    p = subprocess.run([str(AGENTD), "experiment", str(f)], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "axes[0].path:" in p.stderr, p.stderr


def test_every_shipped_experiment_loads():
    names = sorted(p.name for p in EXP.glob("*.toml"))
    assert len(names) >= 4, names
    for p in EXP.glob("*.toml"):
        exp = load_experiment(p)
        assert exp.points() and exp.base.N >= 3


@pytest.mark.slow
def test_the_local_pool_and_a_dask_cluster_give_the_serial_table(tmp_path):
    distributed = pytest.importorskip("distributed")   # the test extra installs it
    from agentd.experiment.executor import DaskCluster

    exp = load_experiment(SMOKE)
    tables = {}
    res = run_experiment(exp, tmp_path / "serial", executor=Serial(), progress=False)
    tables["serial"] = res.files["runs"].read_bytes()
    with LocalPool(2) as pool:
        tables["pool"] = run_experiment(exp, tmp_path / "pool", executor=pool,
                                        progress=False).files["runs"].read_bytes()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with DaskCluster(cluster.scheduler_address) as dask:
            assert dask.workers == 2
            tables["dask"] = run_experiment(exp, tmp_path / "dask", executor=dask,
                                            progress=False).files["runs"].read_bytes()
    assert tables["pool"] == tables["serial"] and tables["dask"] == tables["serial"]
    assert tables["serial"].count(b"\n") == 1 + 2 * 4          # header, 2 points x 4 followers
    assert res.executed == 2 and res.reused == 0


@pytest.mark.slow
@pytest.mark.multiprocess
def test_a_killed_experiment_started_again_gives_the_uninterrupted_table(tmp_path):
    f = tmp_path / "exp.toml"
    f.write_text(SMOKE.read_text().replace("values = [0.5, 2.5]",
                                           "values = [0.5, 1.0, 1.5, 2.0, 2.5]")
                 .replace('"runtime.duration" = 120.0', '"runtime.duration" = 40.0')
                 .replace("[0.0, 60.0, 120.0]", "[0.0, 20.0, 40.0]")
                 .replace("window = 40.0", "window = 10.0")
                 .replace('"../scenarios/', f'"{ROOT}/deploy/scenarios/'))
    whole = run_experiment(load_experiment(f), tmp_path / "whole", executor=Serial(),
                           progress=False)
    out = tmp_path / "cut"
    cmd = [str(AGENTD), "experiment", str(f), "--out", str(out), "--workers", "1",
           "--no-figure", "--no-progress"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    journal = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if journal.is_file() and journal.read_text().count("\n") >= 2:
            break
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    cut_at = journal.read_text().count("\n")
    assert 2 <= cut_at < 5, cut_at
    assert not (out / "runs.csv").exists()
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert f"taken from {journal}" in again.stdout
    assert (out / "runs.csv").read_bytes() == whole.files["runs"].read_bytes()


@pytest.mark.slow
def test_the_bisection_is_agentd_sweeps_on_the_same_runs(tmp_path):
    """The experiment's bisection and agentd.sweep.input_delay_margins, two codes of one
    rule, find the same interval per follower on the same scenario."""
    from agentd.simulate import config_from_scenario
    from agentd.sweep import ConvergenceCriterion, input_delay_margins
    from design.api import design_scenario
    from design.transforms import without_disturbances

    # constant delays, short obs delays (1 s): follower 1 converges within 100 s
    d = _doc(axes=[], set={"runtime.duration": 100.0, "runtime.phases": [0.0, 100.0],
                           "links[kind=act].profile.amp": 0.0,
                           "links[kind=obs].profile.amp": 0.0,
                           "links[kind=obs].profile.offset": 1.0},
             unset=["followers[*].disturbance"],
             bisect={"path": "links[act/{i}/{i}].profile.offset", "lo": 0.0, "hi": 4.0,
                     "tol": 0.25},
             criterion={"window": 40.0, "threshold": 0.5, "relative": True})
    exp = parse_experiment(d)
    res = run_experiment(exp, tmp_path, executor=Serial(), progress=False)
    base = exp.base
    gains = design_scenario(base, best_effort=True, margins=False, warn=lambda m: None)
    crit = ConvergenceCriterion(window=40.0, threshold=0.5, relative=True)
    ref = input_delay_margins(without_disturbances(base), gains, config_from_scenario(base),
                              lo=0.0, hi=4.0, tol=0.25, crit=crit)
    got = {m["follower"]: (m["lo"], m["hi"]) for m in res.margins}
    assert got == {i: (ref.lo[i], ref.hi[i]) for i in base.ids}
    assert res.executed == ref.runs == 2 + exp.bisect.steps
    assert 2.0 <= got[1][0] < got[1][1] <= 2.5      # the exact constant-delay margin: 2.373


@pytest.mark.slow
@pytest.mark.multiprocess
def test_a_live_point_runs_through_the_launcher_and_is_judged_like_a_simulated_one(tmp_path):
    d = _doc(axes=[{"path": "links[kind=act].profile.offset", "values": [0.5]}],
             time_scale=10.0, backend="live",
             set={"runtime.duration": 40.0, "runtime.phases": [0.0, 20.0, 40.0]},
             criterion={"window": 20.0, "threshold": 2.0})
    exp = parse_experiment(d)
    live = run_experiment(exp, tmp_path / "live", progress=False)
    sim = run_experiment(exp, tmp_path / "simulate", backend="simulate", progress=False)
    assert len(live.runs) == len(sim.runs) == 4
    for a, b in zip(live.runs, sim.runs):
        assert a["backend"] == "live" and b["backend"] == "simulate"
        assert a["kept_up"] in (True, False) and a["exit"] in (0, 3, 4)
        if a["kept_up"]:
            assert a["converged"] == b["converged"]
            assert a["rms_1"] == pytest.approx(b["rms_1"], rel=0.05)
    run_dir = next(d for d in (tmp_path / "live" / "live").iterdir() if d.is_dir())
    assert (run_dir / "summary.json").is_file() and (run_dir / "plan.json").is_file()


def test_the_number_of_followers_is_an_axis_through_design_generate(tmp_path):
    d = {"format": "mas-experiment", "version": 1, "name": "n",
         "generate": {"followers": 3, "seed": 1, "duration": 30.0},
         "axes": [{"path": "generate.followers", "values": [3, 5]}],
         "criterion": {"window": 10.0, "threshold": 10.0}}
    exp = parse_experiment(d)
    assert [exp.scenario_at(p, 0).N for p in exp.points()] == [3, 5]
    res = run_experiment(exp, tmp_path, executor=Serial(), progress=False)
    assert [(r["generate.followers"], r["follower"]) for r in res.runs] == \
        [(3, 1), (3, 2), (3, 3)] + [(5, i) for i in range(1, 6)]
    from agentd.experiment.figure import draw

    assert draw(exp, tmp_path).stat().st_size > 10_000
    for bad, msg in [({"axes": [{"path": "generate.folowers", "values": [3]}]},
                      r"^axes\[0\]\.path: generate\.folowers: not a parameter of design generate"),
                     ({"generate": {"followers": 3, "colour": 1}},
                      r"^generate\.colour: unknown key"),
                     ({"scenario": "x.toml"}, r"^scenario: give either scenario \(a file\) or "
                                              r"\[generate\]$")]:
        with pytest.raises(ConfigError, match=msg):
            parse_experiment({**d, **bad})
