"""What a gain's certificate covers: the scenario's delays against Assumption 1.

Lemma ``chap_7_theorem`` holds for input delays with ``0 <= tau_u(t) <= tau_bar``
and ``d tau_u / dt <= tau_hat`` (Assumption ``assump_delay``).  The LMIs are
solved at the scenario's ``[design]`` values of ``tau_bar, tau_hat``; this module
checks what the scenario's links actually do over ``[0, runtime.duration]``:

* each ``act`` link's profile ``tau_u_i(t)``: its maximum (and where) against
  ``tau_bar``, the maximum of its derivative (and where) against ``tau_hat``;
  with the scenario's profile faults on the link (``[[faults]]`` of kind
  ``profile``) the profile is the piecewise one netem applies
  (:func:`scenario.profiles.with_changes`): a change beyond ``tau_bar``, or a jump
  up (its slope on the grid is the jump over one step), is a violation, named
  with its time and the fault's;
* each ``obs`` link's profile: finite maximum over the horizon (Assumption
  ``assump_communication_delay`` needs no more: the observer's stability does
  not depend on the size of the communication delays);
* the **sampled** input delay.  The runtime publishes the actuation every
  ``P = time_scale / publish_hz`` scenario seconds and the plant holds the
  latest delivered value, so the delay the plant sees is ``d(t) = t - t_k`` for
  the send time ``t_k`` of the sample it holds: ``d(t) < max tau_u + H`` with
  ``H = P`` for a link with ``semantics = "network"`` (each sample released at
  ``t_k + tau_u(t_k)``) and ``H = 2 P`` for ``semantics = "paper"`` (a grid
  release every ``P`` of the latest sample sent at or before
  ``t - tau_u(t)``), plus the link's jitter bound.  Between releases ``d``
  grows with slope exactly 1; at a release it jumps down.  Its derivative is
  therefore 1, above the paper's ``tau_hat = 0.8``, and it is not
  differentiable.

The sampled delay is covered by the LMIs with ``tau_hat >= 1``, where the
Lemma sets ``Qbar = 0``: the Lyapunov-Krasovskii functional then has no term in
``tau(t)`` (only ``S`` over ``[t - tau_bar, t]`` and the double integral of
``R``), so its derivative bound uses ``0 <= tau(t) <= tau_bar`` only and holds
for every piecewise-continuous delay in that range, sawtooth included (the
input-delay approach to sampled-data control).  :func:`design.api.design_scenario`
re-solves the LMIs at ``tau_bar' = max_i (max tau_u_i + H_i + jitter_i)`` over
the plant type's followers and ``tau_hat' = 1`` **for the designed gain**
(``Y = K M``, :func:`design.lmi.solve_lmi` with ``K``), so the certificate is
about the gain in the file, not about another gain that a fresh solve would
return.

Pure: profiles and numbers in, frozen records out.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mascore import validators as val
from mascore.errors import ConfigError
from mascore.jsonio import float_of
from scenario.profiles import with_changes

__all__ = ["GRID", "SEMANTICS", "LinkDelayCheck", "DelayCoverage", "ProfileExtremes",
           "profile_extremes", "hold_period", "check_link", "coverage_status",
           "SCENARIO_CERTIFIED", "PROFILE_CERTIFIED", "NOT_COVERED", "LMI_UNCERTIFIED",
           "COVERAGE_STATUSES", "SAMPLED_TAU_HAT"]

#: Grid step (scenario seconds) on which profiles and their derivatives are evaluated.
GRID = 1e-3
#: The link's delivery model (``LinkSpec.semantics``; "network" where the field is absent).
SEMANTICS = ("paper", "network")
#: ``tau_hat`` of the sampled check: the derivative-free case of the Lemma (``Qbar = 0``).
SAMPLED_TAU_HAT = 1.0

#: The gain passes the LMIs at the scenario's sampled input delays (``tau_bar'``, 1).
SCENARIO_CERTIFIED = "SCENARIO_CERTIFIED"
#: The profiles satisfy the design's ``tau_bar, tau_hat`` but the sampled delay does not pass.
PROFILE_CERTIFIED = "PROFILE_CERTIFIED"
#: A profile exceeds ``tau_bar`` or ``tau_hat`` and the sampled check does not pass either.
NOT_COVERED = "NOT_COVERED"
#: The LMIs of the design itself are not certified: nothing is covered.
LMI_UNCERTIFIED = "LMI_UNCERTIFIED"
COVERAGE_STATUSES = (SCENARIO_CERTIFIED, PROFILE_CERTIFIED, NOT_COVERED, LMI_UNCERTIFIED)


@dataclass(frozen=True)
class ProfileExtremes:
    """Maximum of a delay and of its derivative over ``[0, horizon]`` and where."""

    max_tau: float
    t_max_tau: float
    min_tau: float
    t_min_tau: float
    max_rate: float
    t_max_rate: float


def profile_extremes(profile, horizon: float, step: float = GRID) -> ProfileExtremes:
    """Evaluate ``tau(t)`` (clipped, as the runtime uses it) and its slope densely.

    Parameters
    ----------
    profile : scenario.profiles.Profile
    horizon : float
        Scenario duration (> 0).
    step : float
        Grid step; a trace's rows inside ``[0, horizon]`` are added to the grid.

    Returns
    -------
    ProfileExtremes
        The slope is the forward difference on the grid, reported at the middle
        of its interval.
    """
    rows = getattr(profile, "times", None)
    if rows:
        t = _grid(horizon, step)[0]
        r = np.asarray(rows, float)
        t = np.union1d(t, r[(r > 0.0) & (r < horizon)])
        dt = np.diff(t)
    else:
        t, dt = _grid(horizon, step)
    v = profile.tau_array(t)
    rate = np.diff(v) / dt
    k_hi, k_lo, k_r = _first(v, np.max), _first(-v, np.max), _first(rate, np.max)
    return ProfileExtremes(max_tau=float(v[k_hi]), t_max_tau=float(t[k_hi]),
                           min_tau=float(v[k_lo]), t_min_tau=float(t[k_lo]),
                           max_rate=float(rate[k_r]), t_max_rate=float(t[k_r] + dt[k_r] / 2))


@functools.lru_cache(maxsize=8)
def _grid(horizon: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The evaluation grid over ``[0, horizon]`` and its steps (shared by the links; read-only)."""
    n = max(1, int(math.ceil(horizon / step)))
    t = np.minimum(np.arange(n + 1, dtype=float) * step, horizon)
    dt = np.diff(t)
    t.flags.writeable = False
    dt.flags.writeable = False
    return t, dt


def _first(x: np.ndarray, top) -> int:
    """Index of the first stretch's peak where ``x`` comes within ``1e-6`` of its maximum.

    A periodic delay reaches its maximum many times; the first is reported
    (the grid's rounding decides between equal peaks otherwise).
    """
    m = top(x)
    near = x >= m - 1e-6 * max(1.0, abs(float(m)))
    k0 = int(np.argmax(near))
    away = ~near[k0:]
    j = int(np.argmax(away))                # the first index that is not near (0 if none)
    k1 = k0 + j if away[j] else len(x)
    return k0 + int(np.argmax(x[k0:k1]))


def hold_period(semantics: str, publish_period: float) -> float:
    """``H``: the largest age the sample-and-hold adds to the input delay.

    ``publish_period`` for ``network`` semantics (release at send time + tau),
    twice that for ``paper`` semantics (a grid release every period of a sample
    that is itself up to one period old).
    """
    val.choice(semantics, "semantics", SEMANTICS)
    return (2.0 if semantics == "paper" else 1.0) * publish_period


def _t(x: float) -> str:
    return f"{x:.3f} s"


@dataclass(frozen=True)
class LinkDelayCheck:
    """One link's delays over the scenario's duration.

    Attributes
    ----------
    link : str
        ``act/1/1``, ``obs/2/4``.
    kind : str
        ``act`` or ``obs``.
    semantics : str
        ``paper`` or ``network``.
    horizon, grid : float
        ``[0, horizon]`` on a grid of ``grid`` (scenario seconds).
    max_tau, t_max_tau, max_rate, t_max_rate : float
        Largest delay and largest ``d tau / dt``, and where.
    jitter : float
        The link's jitter bound (0 without jitter).
    tau_bar, tau_hat : float or None
        The design's bounds the act link is compared with (None for obs links).
    hold : float
        ``H`` of :func:`hold_period` (act links; 0 for obs links).
    sampled_max : float
        ``max tau + jitter + hold``: the bound of the sampled input delay.
    ok : bool
        Act links: ``max_tau + jitter <= tau_bar`` and ``max_rate <= tau_hat``;
        obs links: a finite maximum.
    violations : tuple of str
        Each bound that fails, with the value and the time.
    """

    link: str
    kind: str
    semantics: str
    horizon: float
    grid: float
    max_tau: float
    t_max_tau: float
    max_rate: float
    t_max_rate: float
    jitter: float = 0.0
    tau_bar: float | None = None
    tau_hat: float | None = None
    hold: float = 0.0
    sampled_max: float = float("nan")
    ok: bool = True
    violations: tuple[str, ...] = ()

    def message(self) -> str:
        """One line for ``design check``."""
        if self.kind == "obs":
            if not self.ok:
                return f"communication delay {self.link}: {'; '.join(self.violations)}"
            return (f"communication delay {self.link}: bounded over [0, {self.horizon:g}] s, "
                    f"max {_t(self.max_tau)} at t = {_t(self.t_max_tau)} "
                    f"({self.semantics} semantics)")
        jit = f" + jitter {_t(self.jitter)}" if self.jitter else ""
        sampled = (f"; sampled (hold {self.hold * 1e3:g} ms, {self.semantics} semantics): "
                   f"< {_t(self.sampled_max)}, slope 1")
        if not self.ok:
            return f"input delay {self.link}: {'; '.join(self.violations)}{sampled}"
        return (f"input delay {self.link}: max {_t(self.max_tau)}{jit} at t = "
                f"{_t(self.t_max_tau)} <= tau_bar {self.tau_bar:g}, max d tau/dt "
                f"{self.max_rate:.4g} at t = {_t(self.t_max_rate)} <= tau_hat "
                f"{self.tau_hat:g}{sampled}")

    def as_dict(self) -> dict:
        return {"link": self.link, "kind": self.kind, "semantics": self.semantics,
                "horizon": self.horizon, "grid": self.grid, "max_tau": self.max_tau,
                "t_max_tau": self.t_max_tau, "max_rate": self.max_rate,
                "t_max_rate": self.t_max_rate, "jitter": self.jitter, "tau_bar": self.tau_bar,
                "tau_hat": self.tau_hat, "hold": self.hold, "sampled_max": self.sampled_max,
                "ok": self.ok, "violations": list(self.violations)}

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "link",
                  error: type[ConfigError] = ConfigError) -> "LinkDelayCheck":
        val.table(d, where, error=error)
        num = lambda k: float_of(val.key(d, k, where, lambda v, f, error: v, error=error),  # noqa: E731
                                 f"{where}.{k}", error=error)
        opt = lambda k: None if d.get(k) is None else num(k)  # noqa: E731
        return cls(link=val.key(d, "link", where, val.string, error=error),
                   kind=val.key(d, "kind", where, val.choice, ("act", "obs"), error=error),
                   semantics=val.key(d, "semantics", where, val.choice, SEMANTICS, error=error),
                   horizon=num("horizon"), grid=num("grid"), max_tau=num("max_tau"),
                   t_max_tau=num("t_max_tau"), max_rate=num("max_rate"),
                   t_max_rate=num("t_max_rate"), jitter=num("jitter"), tau_bar=opt("tau_bar"),
                   tau_hat=opt("tau_hat"), hold=num("hold"), sampled_max=num("sampled_max"),
                   ok=val.key(d, "ok", where, val.boolean, error=error),
                   violations=tuple(str(x) for x in val.key(d, "violations", where, val.array,
                                                            error=error)))


def check_link(link, *, horizon: float, publish_period: float, tau_bar: float | None = None,
               tau_hat: float | None = None, step: float = GRID,
               changes=()) -> LinkDelayCheck:
    """Check one link's profile over ``[0, horizon]``.

    Parameters
    ----------
    link : scenario.links.LinkSpec
        Its ``semantics`` is read with ``getattr(link, "semantics", "network")``.
    horizon : float
        Scenario duration.
    publish_period : float
        ``P``: scenario seconds between two actuation messages.
    tau_bar, tau_hat : float, optional
        The design's bounds (act links).
    step : float
        Evaluation grid.
    changes : sequence of (float, Profile)
        The link's profile faults (:func:`scenario.faults.profile_changes`): the
        profile checked is the link's, changed at each ``at``.
    """
    sem = getattr(link, "semantics", "network")
    changes = tuple(changes)
    ex = profile_extremes(with_changes(link.profile, changes), horizon, step)
    jit = link.jitter.bound() if getattr(link, "jitter", None) is not None else 0.0
    common = dict(link=link.name, kind=link.kind, semantics=sem, horizon=float(horizon),
                  grid=float(step), max_tau=ex.max_tau, t_max_tau=ex.t_max_tau,
                  max_rate=ex.max_rate, t_max_rate=ex.t_max_rate, jitter=float(jit))
    if link.kind == "obs":
        ok = math.isfinite(ex.max_tau + jit)
        bad = () if ok else (f"unbounded over [0, {horizon:g}] s (max {ex.max_tau})",)
        return LinkDelayCheck(**common, ok=ok, violations=bad)
    H = hold_period(sem, publish_period)
    bad: list[str] = []
    top = ex.max_tau + jit
    if tau_bar is not None and not top <= tau_bar:
        what = f"max tau_u {_t(ex.max_tau)}" + (f" + jitter {_t(jit)}" if jit else "")
        bad.append(f"{what} at t = {_t(ex.t_max_tau)} exceeds tau_bar {tau_bar:g}"
                   + _after_change(changes, ex.t_max_tau))
    if tau_hat is not None and not ex.max_rate <= tau_hat:
        bad.append(f"max d tau_u/dt {ex.max_rate:.4g} at t = {_t(ex.t_max_rate)} exceeds "
                   f"tau_hat {tau_hat:g}" + _after_change(changes, ex.t_max_rate, step))
    return LinkDelayCheck(**common, tau_bar=tau_bar, tau_hat=tau_hat, hold=H,
                          sampled_max=top + H, ok=not bad, violations=tuple(bad))


def _after_change(changes, t: float, step: float = 0.0) -> str:
    """`` (profile fault at t = X s)`` when ``t`` is at or after a change (within a step)."""
    at = [a for a, _ in changes if a <= t + step]
    return f" (profile fault at t = {max(at):g} s)" if at else ""


@dataclass(frozen=True)
class DelayCoverage:
    """Whether a follower's gain is certified for the scenario's input delays.

    Attributes
    ----------
    status : str
        One of :data:`COVERAGE_STATUSES`.
    link : LinkDelayCheck
        The follower's act link.
    sampled_tau_bar, sampled_tau_hat : float
        Where the designed gain was re-checked: the largest sampled input delay
        over the followers of its plant type, and :data:`SAMPLED_TAU_HAT`.
    sampled_ok : bool
        The gain passes the LMIs there.
    sampled_max_eig_phi2 : float or None
        ``max eig(Phi_2)`` of that check (None when it has no feasible point).
    reasons : tuple of str
        Why the status is not :data:`SCENARIO_CERTIFIED` (empty when it is).
    publish_period : float
        ``P`` used for the hold (scenario seconds).
    """

    status: str
    link: LinkDelayCheck
    sampled_tau_bar: float
    sampled_tau_hat: float
    sampled_ok: bool
    sampled_max_eig_phi2: float | None
    reasons: tuple[str, ...]
    publish_period: float

    @property
    def scenario_certified(self) -> bool:
        return self.status == SCENARIO_CERTIFIED

    def as_dict(self) -> dict:
        return {"status": self.status, "link": self.link.as_dict(),
                "sampled_tau_bar": self.sampled_tau_bar, "sampled_tau_hat": self.sampled_tau_hat,
                "sampled_ok": self.sampled_ok, "sampled_max_eig_phi2": self.sampled_max_eig_phi2,
                "reasons": list(self.reasons), "publish_period": self.publish_period}

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "delays",
                  error: type[ConfigError] = ConfigError) -> "DelayCoverage":
        val.table(d, where, ("status", "link", "sampled_tau_bar", "sampled_tau_hat",
                             "sampled_ok", "sampled_max_eig_phi2", "reasons", "publish_period"),
                  ("status", "link", "sampled_tau_bar", "sampled_tau_hat", "sampled_ok",
                   "reasons", "publish_period"), error=error)
        num = lambda k: float_of(d[k], f"{where}.{k}", error=error)  # noqa: E731
        return cls(
            status=val.choice(d["status"], f"{where}.status", COVERAGE_STATUSES, error=error),
            link=LinkDelayCheck.from_dict(d["link"], f"{where}.link", error),
            sampled_tau_bar=num("sampled_tau_bar"), sampled_tau_hat=num("sampled_tau_hat"),
            sampled_ok=val.boolean(d["sampled_ok"], f"{where}.sampled_ok", error=error),
            sampled_max_eig_phi2=(None if d.get("sampled_max_eig_phi2") is None
                                  else num("sampled_max_eig_phi2")),
            reasons=tuple(str(r) for r in val.array(d["reasons"], f"{where}.reasons",
                                                    error=error)),
            publish_period=num("publish_period"))


def coverage_status(lmi_certified: bool, profile_ok: bool, sampled_ok: bool) -> str:
    """The :class:`DelayCoverage` status from its three verdicts."""
    if not lmi_certified:
        return LMI_UNCERTIFIED
    if sampled_ok:
        return SCENARIO_CERTIFIED
    return PROFILE_CERTIFIED if profile_ok else NOT_COVERED
