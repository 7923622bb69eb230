"""Whole-scenario orchestration: checks, gains, bounds and margins.

Followers with identical ``(A, B)`` (equal :attr:`Follower.plant_key`) share one
LMI solve and one margin computation: the LMI size depends on the plant, never
on the number of followers.

Length: a little over the project's ~400-line guide: it is the one entry point of
the design (check, design, bound), each a short composition of the pure modules.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from design import checks as ck
from design import delays as dl
from design.exceptions import AssumptionError, InfeasibleError, RegulatorError, SolverError
from design.gains import AgentGains, DesignReport, Gains, RegulatorRecord
from design.margin import DelayMargin, delay_margin
from design.regulator import RegulatorSolution, solve_regulator

__all__ = ["check_scenario", "check_delays", "design_scenario", "plant_groups", "lmi_params",
           "bound_scenario", "publish_period", "PlantBound", "DesignReport"]

Progress = Callable[[str], None] | None


def plant_groups(scenario, keys: dict | None = None) -> dict[str, list]:
    """Followers grouped by ``plant_key`` (insertion order of first appearance)."""
    keys = keys or _plant_keys(scenario)
    groups: dict[str, list] = {}
    for f in scenario.followers:
        groups.setdefault(keys[f.id], []).append(f)
    return groups


def _plant_keys(scenario) -> dict[int, str]:
    """``plant_key`` of every follower, computed once (it hashes the matrices)."""
    return {f.id: f.plant_key for f in scenario.followers}


def _regulators(scenario, lsq: bool) -> dict[int, RegulatorSolution | RegulatorError]:
    """Regulator solution (or the refusal) per follower, solved once per distinct
    ``(A, B, C)``."""
    cache: dict[tuple, RegulatorSolution | RegulatorError] = {}
    out: dict[int, RegulatorSolution | RegulatorError] = {}
    A0, C0 = scenario.leader.A, scenario.leader.C
    for f in scenario.followers:
        key = (f.A.shape, f.B.shape, f.A.tobytes(), f.B.tobytes(), f.C.tobytes())
        if key not in cache:
            try:
                cache[key] = solve_regulator(f.A, f.B, f.C, A0, C0, least_squares=lsq)
            except RegulatorError as exc:
                cache[key] = exc
        r = cache[key]
        if isinstance(r, RegulatorError):
            r = RegulatorError(f"follower {f.id}: {r}", r.residual)
        out[f.id] = r
    return out


def lmi_params(scenario, **overrides):
    """:class:`design.lmi.LmiParams` from the scenario's ``[design]`` table."""
    from design.lmi import LmiParams

    d = scenario.design
    kw = dict(tau_bar=d.tau_bar, tau_hat=d.tau_hat, delta=d.delta, varepsilon=d.varepsilon,
              algorithm=d.algorithm, chi=d.chi if d.algorithm == 2 else None)
    kw.update(overrides)
    return LmiParams(**kw)


def publish_period(scenario, time_scale: float = 1.0) -> float:
    """``P = time_scale / publish_hz``: scenario seconds between two actuation messages."""
    from mascore.validators import time_scale as _ts

    return _ts(time_scale, "time_scale") / scenario.runtime.publish_hz


def check_delays(scenario, *, time_scale: float = 1.0) -> tuple[dl.LinkDelayCheck, ...]:
    """Every link's delays over ``[0, runtime.duration]`` (:mod:`design.delays`).

    Act links are compared with the scenario's ``design.tau_bar`` and
    ``design.tau_hat``; obs links are checked for a finite maximum.  A link's
    profile faults (``[[faults]]`` of kind ``profile``) are part of its profile.
    The order is the scenario's link order.

    Parameters
    ----------
    scenario : scenario.Scenario
    time_scale : float
        Scenario seconds per wall-clock second of the run (``agentd``'s
        ``--time-scale``); sets the publish period of the sample-and-hold.
    """
    from scenario.faults import profile_changes

    P = publish_period(scenario, time_scale)
    d, T = scenario.design, scenario.runtime.duration
    faults = getattr(scenario, "faults", ())
    return tuple(dl.check_link(lk, horizon=T, publish_period=P,
                               tau_bar=d.tau_bar if lk.kind == "act" else None,
                               tau_hat=d.tau_hat if lk.kind == "act" else None,
                               changes=profile_changes(faults, lk.name))
                 for lk in scenario.links)


def _delay_result(c: dl.LinkDelayCheck) -> ck.CheckResult:
    if c.kind == "obs":
        return ck.CheckResult(f"comm_delay[{c.link}]", c.ok, c.message(), c.max_tau)
    return ck.CheckResult(f"input_delay[{c.link}]", c.ok, c.message(), c.max_tau, fatal=False)


def check_scenario(scenario, *, least_squares: bool | None = None, time_scale: float = 1.0,
                   _keys: dict | None = None,
                   _regs: dict | None = None,
                   _delays: tuple | None = None) -> tuple[ck.CheckResult, ...]:
    """Every assumption check of the scenario, in a fixed order.

    Controllability (per follower), spanning tree, Assumption 6 (or 4), the
    observer condition, (heterogeneous) the regulator equations per follower,
    then each link's delays (:func:`check_delays`: an act link beyond
    ``tau_bar`` or ``tau_hat`` is a warning, an unbounded obs link fatal).
    Work is shared between followers with identical matrices.
    """
    lsq = scenario.design.least_squares if least_squares is None else least_squares
    keys = _keys or _plant_keys(scenario)
    out: list[ck.CheckResult] = []
    ranks: dict[str, int] = {}
    for f in scenario.followers:
        k = keys[f.id]
        if k not in ranks:
            ranks[k] = ck.controllability_rank(f.A, f.B)
        out.append(ck.controllability_result(ranks[k], f.n, f.id))
    out.append(ck.spanning_tree(scenario.adjacency(), scenario.ids))
    homog = scenario.mode == "homogeneous"
    out.append(ck.leader_eigenvalues(scenario.leader.A, homogeneous=homog))
    out.append(ck.observer_condition(scenario.leader.A, scenario.L1(), scenario.observer.epsilon))
    if not homog:
        regs = _regs if _regs is not None else _regulators(scenario, lsq)
        for f in scenario.followers:
            s = regs[f.id]
            if isinstance(s, RegulatorError):
                out.append(ck.CheckResult(f"regulator[{f.id}]", False, str(s), s.residual))
            elif s.exact:
                msg = (f"follower {f.id}: regulator equations solved (residual "
                       f"{s.residual:.2g}, rank {s.rank}/{s.unknowns}, "
                       f"{'unique' if s.unique else 'not unique: minimum-norm solution'})")
                out.append(ck.CheckResult(f"regulator[{f.id}]", True, msg, s.residual))
            else:
                out.append(ck.CheckResult(
                    f"regulator[{f.id}]", False,
                    f"follower {f.id}: regulator equations have no exact solution; "
                    f"least-squares approximation accepted (residual {s.residual:.4g}, "
                    "flag LSQ_APPROX)", s.residual, fatal=False))
    delays = _delays if _delays is not None else check_delays(scenario, time_scale=time_scale)
    out.extend(_delay_result(c) for c in delays)
    return tuple(out)


def _sampled_check(f0, K, scenario, tau_bar: float, opt) -> tuple[bool, float | None, str]:
    """Does gain ``K`` pass Algorithm 1's LMIs at ``(tau_bar, tau_hat = 1)``?

    Returns ``(ok, max eig(Phi_2) or None, reason)``.  Algorithm 1 whatever the
    scenario's algorithm: Lemma ``chap_7_theorem`` needs only its LMIs
    (Algorithm 2's ``chi`` bounds the ISS gain, not the delays covered).
    """
    from design.lmi import solve_lmi

    prm = lmi_params(scenario, tau_bar=tau_bar, tau_hat=dl.SAMPLED_TAU_HAT, algorithm=1,
                     chi=None)
    try:
        r = solve_lmi(f0.A, f0.B, prm, replace(opt, best_effort=False), K=K)
    except (InfeasibleError, SolverError) as exc:
        return False, None, (f"the gain fails the LMIs at the sampled input delay's bounds "
                             f"tau_bar' = {tau_bar:.4g}, tau_hat' = 1 ({exc})")
    return True, r.certificate.max_eig_phi2, ""


def _coverage(link: dl.LinkDelayCheck, lmi_ok: bool, sampled: tuple, tau_bar: float,
              P: float) -> dl.DelayCoverage:
    ok, eig, why = sampled
    reasons = [] if ok else list(link.violations) + [why]
    if not ok and not lmi_ok:
        reasons.insert(0, "the LMIs are not certified at the design's tau_bar, tau_hat")
    if not ok and link.ok:
        reasons.insert(0, f"the sampled input delay (< {link.sampled_max:.4g} s, slope 1) is "
                          f"outside tau_hat = {link.tau_hat:g}")
    status = dl.coverage_status(lmi_ok, link.ok, ok)
    return dl.DelayCoverage(status=status, link=link, sampled_tau_bar=tau_bar,
                            sampled_tau_hat=dl.SAMPLED_TAU_HAT, sampled_ok=ok,
                            sampled_max_eig_phi2=eig, reasons=tuple(r for r in reasons if r),
                            publish_period=P)


def design_scenario(scenario, *, least_squares: bool | None = None, best_effort: bool = False,
                    options=None, margins: bool = True, warn: Progress = None,
                    time_scale: float = 1.0) -> Gains:
    """Design the gains of every follower of a scenario.

    Parameters
    ----------
    scenario : scenario.Scenario
    least_squares : bool, optional
        Accept least-squares regulator solutions (flag ``LSQ_APPROX``); default:
        the scenario's ``design.least_squares``.
    best_effort : bool
        Where the LMIs are not certifiable, return the best-effort gain flagged
        ``UNCERTIFIED`` instead of raising :class:`InfeasibleError`.
    options : design.lmi.SolverOptions, optional
        Default: the scenario's solver, SCS as the fallback.
    margins : bool
        Compute each plant type's exact constant-delay margin.
    warn : callable, optional
        Receives warning lines (default: print to stderr).
    time_scale : float
        Scenario seconds per wall-clock second of the run: sets the publish
        period ``P = time_scale / publish_hz`` of the sample-and-hold.

    Returns
    -------
    Gains
        With its :attr:`~design.gains.Gains.report` (a :class:`DesignReport`:
        plant types, LMI solves, timing) set.  Each agent's
        ``certificate.delays`` (:class:`design.delays.DelayCoverage`) says
        whether the gain is certified for the scenario's sampled input delays:
        the designed gain is re-checked against Algorithm 1's LMIs at
        ``tau_bar'`` = the largest sampled input delay of its plant type's
        followers and ``tau_hat' = 1`` (one solve per plant type).

    Raises
    ------
    AssumptionError
        A fatal assumption fails (controllability, spanning tree, observer
        condition, regulator equations); exit 3.
    InfeasibleError, SolverError
        A plant type's LMIs cannot be certified (and not ``best_effort``).
    """
    from design.lmi import SolverOptions, solve_lmi

    t_start = time.perf_counter()
    warn = warn or (lambda m: print(f"design: warning: {m}", file=sys.stderr))
    lsq = scenario.design.least_squares if least_squares is None else least_squares
    d = scenario.design
    opt = options or SolverOptions(solver=d.solver,
                                   fallback="SCS" if d.solver != "SCS" else "CLARABEL")
    homog = scenario.mode == "homogeneous"
    flags: list[str] = []
    keys = _plant_keys(scenario)
    regs = _regulators(scenario, lsq) if not homog else {}
    P = publish_period(scenario, time_scale)
    delays = check_delays(scenario, time_scale=time_scale)
    act = {c.link: c for c in delays if c.kind == "act"}
    results = check_scenario(scenario, least_squares=lsq, _keys=keys, _regs=regs,
                             _delays=delays)
    for r in results:
        if r.ok:
            continue
        if r.fatal:
            if r.name.startswith("regulator["):
                raise RegulatorError(r.message, r.value)
            raise AssumptionError(r.message)
        warn(r.message)
        if r.name in ("assumption6", "assumption4"):
            flags.append(r.name.upper() + "_VIOLATED")
    prm = lmi_params(scenario)
    groups = plant_groups(scenario, keys)
    sols: dict[str, tuple] = {}
    times: dict[str, float] = {}
    for key, fs in groups.items():
        f0 = fs[0]
        who = ", ".join(str(f.id) for f in fs[:8]) + (" ..." if len(fs) > 8 else "")
        try:
            res = solve_lmi(f0.A, f0.B, prm, replace(opt, best_effort=False))
        except (InfeasibleError, SolverError) as exc:
            if not best_effort:
                if isinstance(exc, SolverError):
                    raise SolverError(f"follower(s) {who}: {exc}") from None
                raise InfeasibleError(f"follower(s) {who}: {exc}", exc.status) from None
            res = solve_lmi(f0.A, f0.B, prm, replace(opt, best_effort=True))
            warn(f"follower(s) {who}: LMIs not certifiable ({exc}); best-effort gain "
                 f"UNCERTIFIED with t = {res.certificate.t:.4g}")
        times[key] = res.solve_time
        m = delay_margin(f0.A, f0.B @ res.K) if margins else None
        tb_s = max(act[scenario.link("act", f.id, f.id).name].sampled_max for f in fs)
        sampled = _sampled_check(f0, res.K, scenario, tb_s, opt)
        sols[key] = (res, m, sampled, tb_s)
    agents: list[AgentGains] = []
    m0 = scenario.leader.n
    for f in scenario.followers:
        res, m, sampled, tb_s = sols[keys[f.id]]
        K1 = res.K
        cov = _coverage(act[scenario.link("act", f.id, f.id).name], res.certificate.certified,
                        sampled, tb_s, P)
        if not cov.scenario_certified:
            warn(f"follower {f.id}: gain not certified for the scenario's input delays "
                 f"({cov.status}): {'; '.join(cov.reasons)}")
        if homog:
            X, U = np.eye(f.n), np.zeros((f.p, f.n))
            reg = RegulatorRecord(residual=0.0, note="homogeneous: X = I, U = 0")
            aflags: tuple[str, ...] = ()
        else:
            s = regs[f.id]
            assert isinstance(s, RegulatorSolution)  # refusals were raised by the checks
            X, U = s.X, s.U
            reg = RegulatorRecord(residual=s.residual, rank=s.rank, unknowns=s.unknowns,
                                  unique=s.unique)
            aflags = () if s.exact else ("LSQ_APPROX",)
        assert X.shape == (f.n, m0)
        agents.append(AgentGains(
            id=f.id, plant_key=keys[f.id], A=f.A, B=f.B, K1=K1, K2=U - K1 @ X, X=X, U=U,
            status=res.certificate.status, flags=aflags,
            certificate=replace(res.certificate, mode=res.mode, solve_seconds=res.solve_time,
                                delays=cov),
            regulator=reg, margin=m))
    design = {
        "algorithm": d.algorithm, "tau_bar": d.tau_bar, "tau_hat": d.tau_hat, "delta": d.delta,
        "varepsilon": d.varepsilon, "chi": d.chi, "solver": opt.solver,
        "fallback": opt.fallback, "least_squares": bool(lsq), "best_effort": bool(best_effort),
        "margin": opt.margin, "cert_margin": opt.cert_margin,
        "normalisation": "gamma = 1 (algorithm 1); Phi_3 fixes the scale (algorithm 2)",
        "observer_epsilon": scenario.observer.epsilon,
        "time_scale": float(time_scale), "publish_period": P,
        "sampled_tau_hat": dl.SAMPLED_TAU_HAT,
    }
    checks_doc = tuple({"name": r.name, "ok": r.ok, "fatal": r.fatal, "message": r.message}
                       for r in results)
    report = DesignReport(plant_types=len(groups), followers=len(agents), lmi_solves=len(sols),
                          solve_seconds=times, total_seconds=time.perf_counter() - t_start)
    return Gains(scenario_name=scenario.name, scenario_hash=scenario.hash, mode=scenario.mode,
                 design=design, agents=tuple(agents), flags=tuple(flags), checks=checks_doc,
                 report=report)


@dataclass(frozen=True)
class PlantBound:
    """Certified ``tau_bar`` bounds and exact margins of one plant type."""

    plant_key: str
    followers: tuple[int, ...]
    n: int
    p: int
    tau_bar: float                 # at the scenario's varepsilon
    tau_bar_upper: float
    margin_at_bound: DelayMargin | None     # exact constant-delay margin of the gain at tau_bar
    margin_at_design: DelayMargin | None    # ... of the gain at the scenario's tau_bar
    design_status: str
    search_tau_bar: float | None = None     # with the varepsilon search
    search_varepsilon: float | None = None
    margin_at_search: DelayMargin | None = None
    evaluations: int = 0
    seconds: float = 0.0

    def as_dict(self) -> dict:
        md = lambda m: m.as_dict() if m is not None else None  # noqa: E731
        return {
            "plant_key": self.plant_key, "followers": list(self.followers), "n": self.n,
            "p": self.p, "tau_bar": self.tau_bar, "tau_bar_upper": self.tau_bar_upper,
            "margin_at_bound": md(self.margin_at_bound),
            "margin_at_design": md(self.margin_at_design), "design_status": self.design_status,
            "search_tau_bar": self.search_tau_bar, "search_varepsilon": self.search_varepsilon,
            "margin_at_search": md(self.margin_at_search), "evaluations": self.evaluations,
            "seconds": self.seconds,
        }


def bound_scenario(scenario, *, search: bool = False, tol: float = 1e-3,
                   progress: Progress = None) -> tuple[PlantBound, ...]:
    """Largest certified ``tau_bar`` per plant type (and, optionally, over varepsilon).

    The bounds use the scenario's ``tau_hat``, ``delta``, ``varepsilon``,
    algorithm and ``chi``; each comes with the exact constant-delay margin of the
    gain designed at that bound and of the gain at the scenario's own ``tau_bar``.
    """
    from design.bounds import TauSearch, max_certified_tau_bar, search_varepsilon
    from design.lmi import SolverOptions, solve_lmi

    d = scenario.design
    chi = d.chi if d.algorithm == 2 else None
    out: list[PlantBound] = []
    opt = SolverOptions(solver=d.solver, fallback=None)
    for key, fs in plant_groups(scenario).items():
        t0 = time.perf_counter()
        f0 = fs[0]
        label = f"[followers {','.join(str(f.id) for f in fs[:6])}{'...' if len(fs) > 6 else ''}] "
        if progress:
            progress(f"{label}bisection on tau_bar (varepsilon = {d.varepsilon:g})")
        b = max_certified_tau_bar(f0.A, f0.B, tau_hat=d.tau_hat, delta=d.delta,
                                  varepsilon=d.varepsilon, algorithm=d.algorithm, chi=chi,
                                  search=TauSearch(tol=tol, start=max(d.tau_bar, tol),
                                                   options=opt))
        evals = b.evaluations
        mb = delay_margin(f0.A, f0.B @ b.result.K) if b.result is not None else None
        try:
            rd = solve_lmi(f0.A, f0.B, lmi_params(scenario), opt)
            md, status = delay_margin(f0.A, f0.B @ rd.K), rd.certificate.status
        except (InfeasibleError, ArithmeticError, RuntimeError):
            md, status = None, "NOT_CERTIFIABLE"
        if progress:
            progress(f"{label}certified tau_bar = {b.tau_bar:.4f} ({evals} solves)")
        st = se = ms = None
        if search:
            s = search_varepsilon(f0.A, f0.B, tau_hat=d.tau_hat, delta=d.delta,
                                  algorithm=d.algorithm, chi=chi, tol=max(tol, 2e-3),
                                  options=opt, progress=progress, label=label)
            best = s.best
            if best.tau_bar < b.tau_bar:  # the scenario's own varepsilon was better
                best = b
            st, se = best.tau_bar, best.varepsilon
            ms = delay_margin(f0.A, f0.B @ best.result.K) if best.result is not None else None
            evals += sum(1 for _ in s.tried)
        out.append(PlantBound(plant_key=key, followers=tuple(f.id for f in fs), n=f0.n, p=f0.p,
                              tau_bar=b.tau_bar, tau_bar_upper=b.upper, margin_at_bound=mb,
                              margin_at_design=md, design_status=status, search_tau_bar=st,
                              search_varepsilon=se, margin_at_search=ms, evaluations=evals,
                              seconds=time.perf_counter() - t0))
    return tuple(out)
