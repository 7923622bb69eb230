"""Regenerate every figure and table of docs/reproduction.md: ``.venv/bin/python bench/reproduce.py``.

See docs/reproduction.md for what is reproduced and why.  Everything here is
driven by :func:`agentd.simulate.simulate` (the agents' own model in virtual
time, every link through netem's scheduler), :mod:`agentd.sweep` (convergence
and the input-delay bisection), :mod:`design.transforms` and by the design
package (regulator equations, LMIs of Algorithms 1 and 2, exact delay
margins).  A tool of the repository, not part of the runtime packages: it
writes into ``docs/``.

The module is over 400 lines because it is one document's generator: each
figure's runs and each table's formatting belong to that document and are
read side by side with it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: see agentd/cli.py

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Mapping  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere: the repository's packages
    sys.path.insert(0, str(ROOT))
SCENARIOS = ROOT / "deploy" / "scenarios"

# The paper's printed Algorithm 1 gains at tau_bar = 0.9 (Section "Simulations").
PRINTED_K = {
    1: np.array([[-0.0949, -0.5737, -0.2657]]),
    4: np.array([[-0.0949, -0.5737, -0.2657]]),
    2: np.array([[-0.0953, 0, -0.5383, 0], [0, -0.0953, 0, -0.5383]]),
    3: np.array([[-0.0477, -0.0444, 0.0171, -0.1478, -0.1336, 0.0096],
                 [-0.0444, -0.0477, -0.0171, -0.1336, -0.1478, -0.0096]]),
}


@dataclass(frozen=True)
class AgentLaw:
    """One follower's control law ``u = K1 x + K2 xi`` and where it came from."""

    id: int
    K1: np.ndarray
    K2: np.ndarray
    X: np.ndarray
    U: np.ndarray
    origin: str


@dataclass(frozen=True)
class Laws:
    """Control laws of every follower (what :func:`agentd.model.build_agent` needs)."""

    agents: Mapping[int, AgentLaw]
    origin: str = ""

    def agent(self, i: int) -> AgentLaw:
        return self.agents[i]


def printed_gains(scenario, *, least_squares: bool = False, printed_sign: bool = False) -> Laws:
    """The paper's printed ``K`` with ``(X, U)`` from the regulator equations of ``scenario``.

    ``printed_sign=True`` uses the law as printed in eq. (input_heterogeneous),
    ``u = K1 x - K2 xi`` (see NOTES.md: the derivation needs ``+``); it is
    built here only to show what that sign does.
    """
    from design.regulator import solve_regulator

    out = {}
    for f in scenario.followers:
        K = PRINTED_K[f.id]
        r = solve_regulator(f.A, f.B, f.C, scenario.leader.A, scenario.leader.C,
                            least_squares=least_squares, agent=f.id)
        K2 = r.U - K @ r.X
        out[f.id] = AgentLaw(f.id, K, -K2 if printed_sign else K2, r.X, r.U,
                             "printed K" + (", printed sign" if printed_sign else ""))
    return Laws(out, "paper's printed K" + (" with the printed sign" if printed_sign else ""))


def with_printed_sign(gains, origin: str = "") -> Laws:
    """The same gains with the feed-forward term's sign as printed: ``u = K1 x - K2 xi``."""
    out = {}
    for i in gains.ids if hasattr(gains, "ids") else gains.agents:
        a = gains.agent(i)
        out[i] = AgentLaw(i, a.K1, -a.K2, a.X, a.U, "printed sign")
    return Laws(out, origin or "printed sign")


# --------------------------------------------------------------------------
# Designs


@dataclass
class Design:
    """One gain set used in the reproduction, with everything the tables report."""

    key: str
    label: str
    scenario: object
    gains: object
    algorithm: int
    tau_bar: float
    chi: float | None
    seconds: float
    agents: dict = field(default_factory=dict)
    margins_sim: dict = field(default_factory=dict)   # bisection on simulations
    margin_runs: int = 0

    def row(self) -> dict:
        return {"key": self.key, "label": self.label, "algorithm": self.algorithm,
                "tau_bar": self.tau_bar, "chi": self.chi, "design_s": self.seconds,
                "agents": self.agents, "tau_u_converges": self.margins_sim,
                "bisection_runs": self.margin_runs}


def _cell(v, fmt=".3g") -> str:
    """A table cell: ``v`` formatted with ``fmt``; ``-`` for None and NaN, ``inf``, strings as they are."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, float) and math.isnan(v):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return format(v, fmt)


def describe_gains(scenario, gains) -> dict:
    """Per follower: certificate status, ISS bound, best-effort t, exact margin, K1."""
    from design.margin import delay_margin

    out = {}
    for i in scenario.ids:
        a = gains.agent(i)
        f = scenario.follower(i)
        cert = a.certificate
        m = delay_margin(f.A, f.B @ a.K1)
        out[str(i)] = {
            "status": a.status, "certified": a.certified, "flags": list(a.flags),
            "bound": cert and cert.bound, "t": cert and cert.t,
            "max_eig_phi2": cert and cert.max_eig_phi2,
            "reasons": cert and list(cert.reasons),
            "margin_status": m.status, "margin_tau": m.tau if math.isfinite(m.tau) else None,
            "margin_omega": m.omega if math.isfinite(m.omega) else None,
            "closed_loop_max_re": m.zero_delay_max_re,
            "regulator_residual": a.regulator and a.regulator.residual,
            "K1": np.round(a.K1, 4).tolist(),
        }
    return out


def make_design(scenario, key: str, label: str, *, algorithm: int, tau_bar: float,
                chi: float | None = None, log=print) -> Design:
    """Design gains with ``design_scenario`` in best-effort mode (status reported per agent)."""
    from design.api import design_scenario

    scn = scenario.with_design(algorithm=algorithm, tau_bar=float(tau_bar), chi=chi)
    t0 = time.perf_counter()
    gains = design_scenario(scn, best_effort=True)
    dt = time.perf_counter() - t0
    d = Design(key, label, scn, gains, algorithm, float(tau_bar), chi, dt)
    d.agents = describe_gains(scn, gains)
    st = " ".join(f"{i}:{'C' if a['certified'] else 'U'}" for i, a in d.agents.items())
    log(f"  design {key}: {st} ({dt:.1f} s)")
    return d


# --------------------------------------------------------------------------
# Runs


@dataclass
class ReproductionRun:
    """One regeneration: where outputs go, which rates and horizons are used, and
    everything measured (passed to every step and every table)."""

    figures: Path
    quick: bool = False
    data: dict = field(default_factory=dict)
    designs: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    log: object = print

    # Fig. 2 (a)-(c) at the daemon's default rates; sweeps and bisections at lower rates.
    @property
    def full(self):
        from agentd.simulate import SimConfig

        return SimConfig(duration=400.0 if not self.quick else 240.0, tick_hz=200.0, publish_hz=100.0)

    @property
    def sweep(self):
        from agentd.simulate import SimConfig

        return SimConfig(duration=400.0 if not self.quick else 200.0, tick_hz=50.0, publish_hz=25.0)

    @property
    def bisect(self):
        from agentd.simulate import SimConfig

        return SimConfig(duration=300.0 if not self.quick else 200.0, tick_hz=20.0, publish_hz=10.0)


from agentd.sweep import ConvergenceCriterion  # noqa: E402

#: "converges": the largest tracking-error norm of the last 50 s is at most half the
#: largest of the first 50 s, and at most the largest of the 50 s before.
CONVERGES = ConvergenceCriterion(window=100.0, threshold=0.5, relative=True)
#: "does not grow": the same without the threshold (for gains too slow to converge in the horizon).
NOT_GROWING = ConvergenceCriterion(window=100.0, threshold=math.inf)


def scenario(case: str):
    from scenario import load_scenario

    return load_scenario(SCENARIOS / f"paper_{case}.toml")


from agentd.summary import DIVERGED  # noqa: E402
from mascore.jsonio import to_json  # noqa: E402


def agent_stats(res, i: int, spans=((0, 200), (150, 200), (350, 400))) -> dict:
    t = res.agents[i].t
    e = res.tracking[i]
    out = {}
    with np.errstate(all="ignore"):
        n = np.linalg.norm(e, axis=1)
    for a, b in spans:
        sel = (t >= a) & (t < b) if b < t[-1] else (t >= a)
        if np.any(sel):
            out[f"max_{a:g}_{b:g}"] = float(np.max(n[sel]))
            out[f"max_abs_x{i}1_{a:g}_{b:g}"] = float(np.max(np.abs(e[sel, 0])))
    out["final"] = float(n[-1])
    out["final_vector"] = [float(v) for v in e[-1]]
    out["finite"] = bool(np.all(n < DIVERGED))  # the summary's divergence threshold
    return out


def panel(res, i: int, title: str, note: str = "", shade=()) -> dict:
    return {"t": res.agents[i].t, "e": res.tracking[i], "title": title, "agent": i,
            "note": note, "shade": shade}


def fig2_abc(ctx: ReproductionRun) -> None:
    """Fig. 2 (a)-(c): agent 1's tracking error for the three leader matrices, Algorithm 1 at 0.9."""
    from agentd.plots import plot_panels
    from agentd.simulate import simulate

    ctx.log("Fig. 2 (a)-(c)")
    cfg = ctx.full
    rows, panels, panels_ps = {}, [], []
    names = {"a": "(a) A0 marginally stable", "b": "(b) A0 asymptotically stable",
             "c": "(c) A0 = [[0,1],[0,0]] (violates Assumption 6)"}
    for case in "abc":
        scn = scenario(case)
        if case == "b":
            scn = scn.with_design(least_squares=True)  # agents 1 and 4: no exact solution
        d = make_design(scn, f"fig2{case}", f"Fig. 2({case}): Algorithm 1, tau_bar 0.9",
                        algorithm=1, tau_bar=0.9, log=ctx.log)
        ctx.designs[d.key] = d
        t0 = time.perf_counter()
        res = simulate(d.scenario, d.gains, cfg)
        res_ps = simulate(d.scenario, with_printed_sign(d.gains), ctx.sweep)
        ctx.timings[f"fig2{case}_runs"] = time.perf_counter() - t0
        shade = ((200.0, cfg.duration),)
        rows[case] = {"corrected": {str(i): agent_stats(res, i) for i in d.scenario.ids},
                      "printed_sign": {str(i): agent_stats(res_ps, i) for i in d.scenario.ids},
                      "summary_phases_agent1": res.summary["agents"]["1"]["phases"],
                      "leader_x0": d.scenario.leader.x0.tolist()}
        if case == "b":
            rows[case]["regulator"] = {i: d.agents[i]["regulator_residual"] for i in d.agents}
        st = rows[case]["corrected"]["1"]
        panels.append(panel(res, 1, names[case], f"max |x~11| on [150,200): {st['max_abs_x11_150_200']:.2g}",
                            shade))
        sp = rows[case]["printed_sign"]["1"]
        panels_ps.append(panel(res_ps, 1, names[case] + ", printed sign",
                               f"max |x~11| on [150,200): {sp['max_abs_x11_150_200']:.2g}", shade))
        ctx.log(f"  {case}: agent 1 max error [150,200) {st['max_150_200']:.3g} (printed sign "
                f"{sp['max_150_200']:.3g}); [350,400) {st.get('max_350_400', float('nan')):.3g}")
    plot_panels(panels, ctx.figures / "fig2_abc.png",
                title="Fig. 2 (a)-(c): agent 1, Algorithm 1, tau_bar = 0.9, tau_u = 0.5; "
                      "disturbances on [200, 400] (shaded)")
    plot_panels(panels_ps, ctx.figures / "fig2_abc_printed_sign.png",
                title="The same with the printed control law u = K1 x - K2 xi")
    ctx.data["fig2_abc"] = rows


def fig2_def(ctx: ReproductionRun) -> None:
    """Fig. 2 (d)-(f): Algorithm 1 against Algorithm 2 as tau_bar (and tau_u = tau_bar - 0.4) grows."""
    from agentd.plots import plot_panels
    from agentd.simulate import simulate
    from design.transforms import with_input_delay, without_disturbances

    ctx.log("Fig. 2 (d)-(f)")
    base = without_disturbances(scenario("a"))
    taus = (0.9, 2.4, 5.5) if not ctx.quick else (0.9, 5.5)
    cfg = ctx.sweep
    panels1, panels2, rows = [], [], {}
    for tb in taus:
        if tb == 0.9 and "fig2a" in ctx.designs:  # the same LMIs as Fig. 2(a): reuse its gains
            d1 = ctx.designs["fig2a"]
            d1 = Design("fig2a", d1.label, base.with_design(**dataclasses.asdict(d1.scenario.design)),
                        d1.gains, 1, 0.9, None, d1.seconds, d1.agents)
        else:
            d1 = make_design(base, f"alg1_{tb:g}", f"Algorithm 1, tau_bar {tb:g}", algorithm=1,
                             tau_bar=tb, log=ctx.log)
            ctx.designs[d1.key] = d1
        d2 = make_design(base, f"alg2_1e5_{tb:g}", f"Algorithm 2, chi 1e5, tau_bar {tb:g}",
                         algorithm=2, tau_bar=tb, chi=1e5, log=ctx.log)
        ctx.designs[d2.key] = d2
        tau_u = tb - 0.4
        for d, plist in ((d1, panels1), (d2, panels2)):
            res = simulate(with_input_delay(d.scenario, tau_u), d.gains, cfg)
            rows[d.key] = {str(i): agent_stats(res, i) for i in d.scenario.ids}
            a2 = d.agents["2"]
            plist.append(panel(res, 2, f"{d.label}, tau_u {tau_u:g}",
                               f"agent 2: {'certified' if a2['certified'] else 'UNCERTIFIED'}, "
                               f"exact margin {_cell(a2['margin_tau'])} s"))
    d = make_design(base, "alg2_2.5e5_5.6", "Algorithm 2, chi 2.5e5, tau_bar 5.6", algorithm=2,
                    tau_bar=5.6, chi=2.5e5, log=ctx.log)
    ctx.designs[d.key] = d
    plot_panels(panels1 + panels2, ctx.figures / "fig2_def.png",
                title="Fig. 2 (d)-(f): agent 2, no disturbances; top Algorithm 1, bottom "
                      "Algorithm 2 (chi = 1e5), at tau_u = tau_bar - 0.4", ncols=len(panels1))
    ctx.data["fig2_def"] = rows


def fig3(ctx: ReproductionRun) -> None:
    """Fig. 3: Algorithm 2 at tau_bar = 2.4 for chi = 1, 10, ..., 1e5 (tau_u = 2.0)."""
    from agentd.plots import plot_panels
    from agentd.simulate import simulate
    from design.transforms import with_input_delay, without_disturbances

    ctx.log("Fig. 3")
    base = without_disturbances(scenario("a"))
    chis = (1.0, 10.0, 100.0, 1e3, 1e4, 1e5) if not ctx.quick else (1.0, 1e5)
    panels, rows = [], {}
    for k, chi in enumerate(chis):
        key = f"alg2_{chi:g}_2.4"
        d = ctx.designs.get("alg2_1e5_2.4") if chi == 1e5 else None
        if d is None:
            d = make_design(base, key, f"Algorithm 2, chi {chi:g}, tau_bar 2.4", algorithm=2,
                            tau_bar=2.4, chi=chi, log=ctx.log)
            ctx.designs[d.key] = d
        res = simulate(with_input_delay(d.scenario, 2.0), d.gains, ctx.sweep)
        rows[d.key] = {str(i): agent_stats(res, i) for i in d.scenario.ids}
        a2 = d.agents["2"]
        panels.append(panel(res, 2, f"({'abcdef'[k]}) chi = {chi:g}",
                            f"agent 2: {'certified' if a2['certified'] else 'UNCERTIFIED'}, "
                            f"bound {_cell(a2['bound'])}, exact margin {_cell(a2['margin_tau'])} s"))
    plot_panels(panels, ctx.figures / "fig3_chi.png",
                title="Fig. 3: Algorithm 2 at tau_bar = 2.4 (tau_u = 2.0), agent 2, no disturbances")
    ctx.data["fig3"] = rows


def sim_margin(scn, gains, cfg, hi: float, lo: float = 0.0,
               tol: float | None = None) -> tuple[dict, int]:
    """Bisection of tau_u per follower ("converges"; "not growing" where even ``lo`` does not converge)."""
    from agentd.sweep import input_delay_margins
    from design.transforms import without_disturbances

    scn = without_disturbances(scn)
    tol = tol or (0.05 if hi <= 8 else 0.1)
    m = input_delay_margins(scn, gains, cfg, lo=lo, hi=hi, tol=tol,
                            crit=CONVERGES)
    runs = m.runs
    out = {str(i): {"criterion": "converges", "lo": m.lo[i], "hi": m.hi[i]} for i in m.lo}
    slow = [i for i in m.lo if math.isnan(m.lo[i])]
    if slow:  # not even tau_u = 0 converges within the horizon: fall back to "does not grow"
        m2 = input_delay_margins(scn, gains, cfg, lo=lo, hi=hi, tol=tol,
                                 crit=NOT_GROWING, agents=slow)
        runs += m2.runs
        for i in slow:
            out[str(i)] = {"criterion": "not growing", "lo": m2.lo[i], "hi": m2.hi[i]}
    return out, runs


def margins(ctx: ReproductionRun) -> None:
    """Largest tau_u for which the simulated time-varying run converges, for every design."""
    ctx.log("bisection on tau_u (simulated convergence)")
    for key, d in ctx.designs.items():
        taus = [a["margin_tau"] for a in d.agents.values() if a["margin_tau"] is not None]
        hi = min(25.0, 1.5 * max(taus) + 1.0) if taus else 25.0
        t0 = time.perf_counter()
        out, runs = sim_margin(d.scenario, d.gains, ctx.bisect, hi)
        d.margins_sim, d.margin_runs = out, runs
        ctx.log(f"  {key}: " + ", ".join(f"{i}: {_cell(v['lo'])}..{_cell(v['hi'])}"
                                         + ("*" if v["criterion"] != "converges" else "")
                                         for i, v in out.items())
                + f" ({runs} runs, {time.perf_counter() - t0:.1f} s)")


def sensitivity(ctx: ReproductionRun) -> None:
    """Message rate and ordering policy: errors of Fig. 2(a)'s run and the simulated tau_u margin."""
    from agentd.plots import plot_panels
    from agentd.simulate import SimConfig, simulate
    from design.transforms import with_ordering

    ctx.log("sensitivity")
    d = ctx.designs["fig2a"]
    dur = ctx.full.duration
    rates = (100.0, 20.0, 5.0, 1.0) if not ctx.quick else (100.0, 5.0)
    rows, panels = {}, []
    for hz in rates:
        cfg = SimConfig(duration=dur, tick_hz=max(2.0 * hz, 20.0), publish_hz=hz)
        res = simulate(d.scenario, d.gains, cfg)
        rows[f"{hz:g}"] = {"tick_hz": cfg.tick_hz,
                           "phases": {i: [p["rms_tracking"] for p in a["phases"]]
                                      for i, a in res.summary["agents"].items()},
                           "agent1": agent_stats(res, 1)}
        panels.append(panel(res, 1, f"messages at {hz:g} Hz (ticks {cfg.tick_hz:g} Hz)",
                            f"rms x~1 on [100,200): {_cell(res.summary['agents']['1']['phases'][1]['rms_tracking'])}",
                            ((200.0, dur),)))
    plot_panels(panels, ctx.figures / "sensitivity_rate.png", ncols=len(panels),
                title="Fig. 2(a)'s run with the observer and actuation messages at lower rates (agent 1)")
    ctx.data["rate"] = rows

    bis = {}
    for hz in ((10.0, 50.0) if not ctx.quick else (10.0,)):
        cfg = SimConfig(duration=ctx.bisect.duration, tick_hz=2.0 * hz, publish_hz=hz)
        if cfg == ctx.bisect and d.margins_sim:
            bis[f"{hz:g}"] = d.margins_sim  # computed by the margins step with these rates
        else:  # a narrower bracket around the exact margins (about 2.3 s) saves runs
            bis[f"{hz:g}"], _ = sim_margin(d.scenario, d.gains, cfg, 2.8, lo=1.8, tol=0.03)
        ctx.log(f"  tau_u margin at {hz:g} Hz: " + ", ".join(f"{i}: {_margin_cell(v)}" for i, v in bis[f"{hz:g}"].items()))
    ctx.data["rate_margin"] = bis

    orders = {}
    cfg = SimConfig(duration=dur, tick_hz=100.0, publish_hz=50.0)
    for pol in ("exact", "fifo"):
        res = simulate(with_ordering(d.scenario, pol), d.gains, cfg)
        ag = res.summary["agents"]
        orders[pol] = {
            "phases": {i: [p["rms_tracking"] for p in a["phases"]] for i, a in ag.items()},
            "age_2_at_4": ag["4"]["delays"].get("2"),
            "reordered_2_4": res.stats["netem"]["obs/2/4"]["reordered"],
            "stale_at_4": res.summary["counters"]["model"]["4"]["stale"],
        }
        if pol == "exact" and d.margins_sim:
            orders[pol]["tau_u_margin"] = d.margins_sim  # the scenario's links are all exact
        else:
            orders[pol]["tau_u_margin"], _ = sim_margin(with_ordering(d.scenario, pol), d.gains,
                                                        ctx.bisect, 4.0)
        ctx.log(f"  {pol}: age of 2's samples at 4 {orders[pol]['age_2_at_4']}, tau_u margin "
                + ", ".join(f"{i}: {_margin_cell(v)}" for i, v in orders[pol]["tau_u_margin"].items()))
    ctx.data["ordering"] = orders


def semantics(ctx: ReproductionRun) -> None:
    """The paper scenario (a) under both delay semantics: per-link age, errors, tolerated tau_u."""
    import numpy as np

    from agentd.simulate import simulate
    from design.api import design_scenario
    from design.transforms import with_semantics

    ctx.log("delay semantics: paper (receive time) against network (send time)")
    base = scenario("a")
    gains = design_scenario(base, warn=lambda m: None)
    out: dict = {"links": {}, "agents": {}, "margins": {}}
    for sem in ("paper", "network"):
        scn = with_semantics(base, sem)
        res = simulate(scn, gains, ctx.full)
        for lk in scn.links:
            key = "act" if lk.kind == "act" else str(lk.src)
            age = res.agents[lk.dst].series.get(f"age_{key}")
            if age is not None:
                a = age[:, 0]
                a = a[np.isfinite(a)]
                out["links"].setdefault(lk.name, {})[sem] = {
                    "mean": float(a.mean()), "min": float(a.min()), "max": float(a.max()),
                    "tau_mean": float(np.mean(lk.profile.tau_array(res.agents[lk.dst].t)))}
        for i in scn.ids:
            t, n = res.agents[i].t, res.tracking_norm(i)
            rms = [float(np.sqrt(np.mean(n[(t >= a) & (t < b)] ** 2)))
                   for a, b in ((0, 100), (100, 200), (200, 400.001))]
            out["agents"].setdefault(str(i), {})[sem] = {"rms": rms}
        m, _ = sim_margin(scn, gains, ctx.bisect, 3.0)
        out["margins"][sem] = m
    ctx.data["semantics"] = out


def table_semantics(ctx: ReproductionRun) -> str:
    d = ctx.data.get("semantics")
    if not d:
        return "(not run)"
    lines = ["| link | profile's mean tau | age paper: mean (min..max) | age network: mean (min..max) |",
             "|---|---|---|---|"]
    for name, v in d["links"].items():
        p, n = v["paper"], v["network"]
        lines.append(f"| {name} | {p['tau_mean']:.3f} | {p['mean']:.3f} ({p['min']:.2f}..{p['max']:.2f}) "
                     f"| {n['mean']:.3f} ({n['min']:.2f}..{n['max']:.2f}) |")
    lines += ["", "| follower | RMS tracking [0,100) paper / network | [100,200) | [200,400] "
              "| tolerated tau_u paper | network |", "|---|---|---|---|---|---|"]
    for i, v in d["agents"].items():
        p, n = v["paper"], v["network"]
        cells = [f"{_cell(a)} / {_cell(b)}" for a, b in zip(p["rms"], n["rms"])]
        mp, mn = d["margins"]["paper"][i], d["margins"]["network"][i]
        lines.append(f"| {i} | " + " | ".join(cells)
                     + f" | {_cell(mp['lo'])}..{_cell(mp['hi'])} | {_cell(mn['lo'])}..{_cell(mn['hi'])} |")
    return "\n".join(lines)


def certified_bounds(ctx: ReproductionRun) -> None:
    """Largest certified tau_bar of Algorithm 1 per plant (design.bounds)."""
    from design.bounds import TauSearch, max_certified_tau_bar

    ctx.log("largest certified tau_bar (Algorithm 1)")
    scn = scenario("a")
    dp = scn.design
    out, seen = {}, {}
    for f in scn.followers:
        if f.plant_key in seen:
            out[str(f.id)] = seen[f.plant_key]
            continue
        t0 = time.perf_counter()
        b = max_certified_tau_bar(f.A, f.B, tau_hat=dp.tau_hat, delta=dp.delta,
                                  varepsilon=dp.varepsilon, search=TauSearch(tol=0.02))
        r = {"tau_bar": b.tau_bar, "upper": b.upper if math.isfinite(b.upper) else None,
             "evaluations": b.evaluations, "seconds": time.perf_counter() - t0}
        seen[f.plant_key] = out[str(f.id)] = r
        ctx.log(f"  agent {f.id}: certified up to {b.tau_bar:.3g} (fails at {b.upper:.3g})")
    ctx.data["certified_tau_bar"] = out


# --------------------------------------------------------------------------
# The document: generated tables between markers, prose by hand


def _margin_cell(v: dict | None) -> str:
    if not v:
        return "-"
    lo, hi, crit = v.get("lo"), v.get("hi"), v.get("criterion", "converges")
    star = "" if crit == "converges" else " (not growing)"
    if lo is None or (isinstance(lo, float) and math.isnan(lo)):
        return f"< {_cell(hi, '.2f')}" if hi not in (None, 0.0) else "none" + star
    if hi is None or (isinstance(hi, float) and math.isinf(hi)):
        return f">= {_cell(lo, '.2f')}" + star
    return f"{_cell(lo, '.2f')}" + star


def table_designs(ctx: ReproductionRun) -> str:
    lines = ["| gain set | agent | LMI status | gamma/(2 delta lambda_min P) | best-effort t "
             "| max Re eig(A+BK) | exact constant-delay margin (s) | largest tau_u converging (sim., s) |",
             "|---|---|---|---|---|---|---|---|"]
    for d in ctx.designs.values():
        for i, a in d.agents.items():
            st = a["status"] + (" + LSQ_APPROX" if "LSQ_APPROX" in a["flags"] else "")
            mt = a["margin_tau"]
            mcell = ("stable for all delays" if a["margin_status"] == "stable_for_all_delays"
                     else "unstable at 0" if a["margin_status"] == "unstable_at_zero_delay"
                     else _cell(mt, ".3f"))
            lines.append(f"| {d.label} | {i} | {st} | {_cell(a['bound'])} | {_cell(a['t'])} | "
                         f"{_cell(a['closed_loop_max_re'])} | {mcell} | {_margin_cell(d.margins_sim.get(i))} |")
    return "\n".join(lines)


def table_fig2abc(ctx: ReproductionRun) -> str:
    rows = ctx.data.get("fig2_abc", {})
    lines = ["| case | control law | agent 1: max abs x~11 on [150, 200) | max norm on [150, 200) "
             "| max norm on [350, 400] (disturbed) | x~1 at the end |",
             "|---|---|---|---|---|---|"]
    for case, r in rows.items():
        for law in ("corrected", "printed_sign"):
            s = r[law]["1"]
            lines.append(f"| ({case}) | {'u = K1 x + K2 xi' if law == 'corrected' else 'printed: u = K1 x - K2 xi'} "
                         f"| {_cell(s.get('max_abs_x11_150_200'))} | {_cell(s.get('max_150_200'))} "
                         f"| {_cell(s.get('max_350_400'))} | [{', '.join(_cell(v) for v in s['final_vector'])}] |")
    return "\n".join(lines)


def table_rate(ctx: ReproductionRun) -> str:
    rows = ctx.data.get("rate", {})
    lines = ["| messages (Hz) | ticks (Hz) | RMS tracking, agents 1-4, [0, 100) | [100, 200) | [200, 400] |",
             "|---|---|---|---|---|"]
    for hz, r in rows.items():
        ph = r["phases"]
        cols = [" / ".join(_cell(ph[i][k]) for i in sorted(ph, key=int)) for k in range(3)]
        lines.append(f"| {hz} | {r['tick_hz']:g} | " + " | ".join(cols) + " |")
    bis = ctx.data.get("rate_margin", {})
    if bis:
        lines += ["", "| messages (Hz) | largest tau_u converging, agents 1-4 (s) |", "|---|---|"]
        for hz, r in bis.items():
            lines.append(f"| {hz} | " + " / ".join(_margin_cell(r[i]) for i in sorted(r, key=int)) + " |")
    return "\n".join(lines)


def table_ordering(ctx: ReproductionRun) -> str:
    rows = ctx.data.get("ordering", {})
    lines = ["| ordering | RMS tracking agent 4, phases | age of 2's samples at 4: mean / max (s) "
             "| overtaken on 2->4 | stale at 4 | largest tau_u converging, agents 1-4 (s) |",
             "|---|---|---|---|---|---|"]
    for pol, r in rows.items():
        age = r["age_2_at_4"] or {}
        lines.append(f"| {pol} | {' / '.join(_cell(v) for v in r['phases']['4'])} | "
                     f"{_cell(age.get('mean'))} / {_cell(age.get('max'))} | {r['reordered_2_4']} | "
                     f"{r['stale_at_4'].get('obs_2')} | "
                     + " / ".join(_margin_cell(r["tau_u_margin"][i]) for i in sorted(r["tau_u_margin"], key=int))
                     + " |")
    return "\n".join(lines)


def table_bounds(ctx: ReproductionRun) -> str:
    rows = ctx.data.get("certified_tau_bar", {})
    lines = ["| agent | largest certified tau_bar, Algorithm 1 | first failing value | LMI solves |",
             "|---|---|---|---|"]
    for i, r in rows.items():
        lines.append(f"| {i} | {_cell(r['tau_bar'])} | {_cell(r['upper'])} | {r['evaluations']} |")
    return "\n".join(lines)


def table_timing(ctx: ReproductionRun) -> str:
    t = ctx.timings
    return (f"Regenerated in {t.get('total', float('nan')):.0f} s wall ({t.get('cpu', float('nan')):.0f} s of CPU) "
            f"on a {os.cpu_count()}-core machine "
            f"(load average {t.get('load_start', float('nan')):.1f} at the start, "
            f"{t.get('load_end', float('nan')):.1f} at the end; shared with other work), "
            f"{'quick mode, ' if ctx.quick else ''}"
            f"of which: " + ", ".join(f"{k} {v:.0f} s" for k, v in t.items()
                                      if k.startswith("step_")) + ".")


def update_doc(path: Path, blocks: Mapping[str, str]) -> None:
    """Replace ``<!-- BEGIN name -->...<!-- END name -->`` blocks of ``path``."""
    import re

    text = path.read_text() if path.exists() else ""
    for name, body in blocks.items():
        pat = re.compile(rf"(<!-- BEGIN {re.escape(name)} -->\n).*?(<!-- END {re.escape(name)} -->)", re.S)
        if pat.search(text):
            text = pat.sub(lambda m: m.group(1) + body.rstrip() + "\n" + m.group(2), text)
        else:
            text += f"\n<!-- BEGIN {name} -->\n{body.rstrip()}\n<!-- END {name} -->\n"
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/reproduce.py", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter horizons, fewer designs (development)")
    ap.add_argument("--docs", default=str(ROOT / "docs"), help="docs directory (default: the repo's)")
    ap.add_argument("--only", nargs="*", help="steps to run (default all): fig2abc fig2def fig3 "
                                             "bounds margins sensitivity semantics")
    a = ap.parse_args(argv)
    docs = Path(a.docs)
    ctx = ReproductionRun(figures=docs / "figures", quick=a.quick)
    ctx.figures.mkdir(parents=True, exist_ok=True)
    steps = [("fig2abc", fig2_abc), ("fig2def", fig2_def), ("fig3", fig3),
             ("bounds", certified_bounds), ("margins", margins), ("sensitivity", sensitivity),
             ("semantics", semantics)]
    chosen = set(a.only or [s for s, _ in steps])
    t_all = time.perf_counter()
    cpu_all = time.process_time()
    ctx.timings["load_start"] = os.getloadavg()[0]
    for name, fn in steps:
        if name in chosen:
            t0 = time.perf_counter()
            fn(ctx)
            ctx.timings[f"step_{name}"] = time.perf_counter() - t0
    ctx.timings["total"] = time.perf_counter() - t_all
    ctx.timings["cpu"] = time.process_time() - cpu_all
    ctx.timings["load_end"] = os.getloadavg()[0]
    data = {"designs": {k: d.row() for k, d in ctx.designs.items()}, **ctx.data,
            "timings": ctx.timings, "quick": ctx.quick}
    if chosen == {s for s, _ in steps}:
        (ctx.figures / "reproduction.json").write_text(json.dumps(to_json(data), indent=1, allow_nan=False) + "\n")
        update_doc(docs / "reproduction.md", {
            "designs": table_designs(ctx), "fig2abc": table_fig2abc(ctx), "rate": table_rate(ctx),
            "ordering": table_ordering(ctx), "bounds": table_bounds(ctx), "timing": table_timing(ctx),
            "semantics": table_semantics(ctx),
        })
    else:  # a partial run refreshes its figures only; the document keeps the full run's tables
        (ctx.figures / "reproduction.partial.json").write_text(json.dumps(to_json(data), indent=1, allow_nan=False) + "\n")
    ctx.log(f"done in {ctx.timings['total']:.0f} s; figures and data in {ctx.figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
