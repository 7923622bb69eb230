"""bench/bench_scale.py's budgets and stop rule (pure), and its refused options."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import benchlib_scale as bs  # noqa: E402


def _row(n=4, total=40.0, late=1.0, overruns=0.05, release=1.0, **kw):
    r = {"N": n, "edges": n + n // 2, "total": total, "lateness_p99_ms": late,
         "overrun_pct": overruns, "release": {"p99_ms": release}, "cpu": {"netem": 10.0,
                                                                          "monitor": 5.0},
         "agent_cpu_mean": 4.0, "agent_cpu_max": 5.0, "rss_mean": 80.0, "rss_max": 100.0,
         "msgs": {"total": 1300.0}, "live_vs_sim": 0.001, "steal": 0.1, "others": 2.0,
         "bench_self": 3.0, "load_before": 0.1, "load_window": 1.0}
    r.update(kw)
    return r


def test_budgets_each_one_named():
    assert bs.budget_misses(_row()) == []
    assert bs.budget_misses(_row(total=150.0)) == []        # CPU saturates, it is no budget
    (m,) = bs.budget_misses(_row(late=2.01))
    assert m.startswith("tick lateness p99 2.01 ms")
    (m,) = bs.budget_misses(_row(overruns=0.11))
    assert m.startswith("overruns 0.110 %")
    (m,) = bs.budget_misses(_row(release=2.5))
    assert m.startswith("release error p99 2.50 ms")
    assert len(bs.budget_misses(_row(release=float("nan")))) == 1


def test_saturation_is_cores_lateness_or_overruns_not_the_one_core_budget():
    assert bs.saturation(_row(total=150.0, release=9.0), cores=2) == []
    (m,) = bs.saturation(_row(total=180.0), cores=2)
    assert "90 % of 2 cores" in m
    assert bs.saturation(_row(total=180.0), cores=4) == []
    assert len(bs.saturation(_row(late=3.0, overruns=1.0), cores=2)) == 2


def test_verdict_names_the_largest_size_and_what_the_next_missed():
    rows = [_row(4), _row(8, total=70.0), _row(16, total=120.0, late=2.5),
            _row(32, total=185.0)]
    lines = bs.verdict_lines(rows, 8, rows[2], {"N": 32, "reasons": bs.saturation(rows[3], 2)},
                             2)
    assert lines[1] == ("largest N within every budget: 8; at N = 16: tick lateness p99 "
                        "2.50 ms > 2 ms")
    assert lines[2].startswith("stopped at N = 32: total CPU 185.0 %")
    lines = bs.verdict_lines(rows[:1], None, rows[0] | {"release": {"p99_ms": 3.0}}, None, 2)
    assert "none (N = 4: release error p99 3.00 ms" in lines[1]
    assert "not saturated up to N = 4" in lines[2]


def test_table_has_a_row_per_size_and_markdown():
    rows = [_row(4), _row(8)]
    t = bs.table(rows).splitlines()
    assert len(t) == 4 and "live-sim worst %" in t[0]
    md = bs.table(rows, markdown=True).splitlines()
    assert md[1].count("---|") == len(bs.COLUMNS) and md[2].startswith("| 4 | 6 | 40.0 | - |")
    fl = _row(4, floor={"total": 20.5, "lateness_p99_ms": 0.31, "release_p99_ms": 0.42})
    cells = bs.row_cells(fl)
    assert cells[3] == "20.5" and "0.31" in cells and "0.42" in cells


def test_the_release_budget_is_against_the_floor_when_there_is_one():
    floor = {"total": 20.0, "lateness_p99_ms": 0.3, "release_p99_ms": 1.0}
    assert bs.budget_misses(_row(release=1.5, floor=floor)) == []
    (m,) = bs.budget_misses(_row(release=1.51, floor=floor))
    assert m == "release error p99 1.51 ms > 1.5x its floor 1.00 ms"
    # a tight floor: 1.5x of it is the budget, even under the 2 ms fallback
    (m,) = bs.budget_misses(_row(release=1.0, floor=dict(floor, release_p99_ms=0.5)))
    assert "1.5x its floor 0.50 ms" in m
    assert bs.budget_misses(_row(release=1.9, floor=None)) == []


def test_the_slope_per_follower_is_over_the_sizes_that_kept_up():
    rows = [_row(4, total=30.0), _row(8, total=50.0), _row(16, total=90.0),
            _row(32, total=190.0, kept_up=False)]
    assert bs.slope_per_follower(rows) == pytest.approx(5.0)
    assert bs.slope_per_follower(rows[:1]) is None
    lines = bs.verdict_lines(rows[:3], 8, rows[2], None, 2)
    assert any(x.startswith("CPU per added follower: 5.00 %") for x in lines)


@pytest.mark.parametrize("argv", [["--sizes", "8,4"], ["--sizes", "4,x"], ["--sizes", "0"],
                                  ["--seconds", "50", "--duration", "60"]])
def test_bad_options_exit_2_before_running(argv, capsys):
    import bench_scale

    assert bench_scale.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("bench_scale: "), err


def test_a_run_that_did_not_keep_up_is_a_miss_and_says_why():
    log = "\n".join([
        "  t =    4 s of 60 (  7 %), 56 s left; 1: |e_y| 0.8",
        "run_cluster.sh: netem (pid 29870) is hung (no heartbeat for 1.06 s): kill -9",
        "run_cluster.sh: netem exited with signal KILL; restart 1 of 5 in 0.5 s (policy on-failure)",
        "run_cluster.sh: netem (pid 30364) is hung (no heartbeat for 1.04 s): kill -9",
        "run_cluster.sh: netem exited with signal KILL; restart 2 of 5 in 1.0 s (policy on-failure)",
        "the host did not keep up at time scale 1: 99.7 % of deliveries missed their tick " + "x" * 300,
    ])
    why = bs.run_log_reasons(log)
    assert why[0] == "netem (pid 29870) is hung (no heartbeat for 1.06 s): kill -9"
    assert why[3] == "1 more such lines"
    assert why[-1].startswith("the host did not keep up at time scale 1: 99.7 %")
    assert len(why[-1]) == 240
    assert bs.run_log_reasons("t = 4 s\nrun r1 finished: /tmp/x\n") == []
    r = _row(kept_up=False, run_notes=why)
    (m,) = bs.budget_misses(r)
    assert m.startswith("the host did not keep up (run_cluster.sh exit 4): netem (pid 29870)")
    assert bs.saturation(r, 2) == [m]
    assert bs.budget_misses(_row(kept_up=True, run_notes=[])) == []
