"""The gains file: what ``design gains`` writes and ``agentd`` reads.

JSON, versioned::

    {"format": "mas-gains", "version": 1,
     "scenario": {"name": ..., "hash": ..., "mode": ...},
     "design": {algorithm, tau_bar, tau_hat, delta, varepsilon, chi, solver,
                least_squares, best_effort, margin, cert_margin},
     "flags": [...],                  # e.g. "ASSUMPTION6_VIOLATED"
     "checks": [{"name", "ok", "message"}, ...],
     "agents": [{"id", "plant_key", "A", "B", "K1", "K2", "X", "U",
                 "status": "CERTIFIED" | "UNCERTIFIED", "flags": ["LSQ_APPROX"?],
                 "certificate": {..., "delays": {...}}, "regulator": {...},
                 "margin": {...}}, ...]}

``status`` is the LMI certificate at the design's ``tau_bar, tau_hat``.
``certificate.delays`` (:class:`design.delays.DelayCoverage`) says what that
covers of the scenario: ``status`` ``SCENARIO_CERTIFIED`` (the gain passes the
LMIs at the scenario's sampled input delays), ``PROFILE_CERTIFIED`` (the act
link's ``tau_u(t)`` is within the design's bounds, the sampled delay is not
covered), ``NOT_COVERED`` or ``LMI_UNCERTIFIED``, with the act link's check
(maximum delay and derivative, their times, the hold, the violations) under
``link``.  Files written before it was recorded have no ``delays``: they load,
and :attr:`AgentGains.coverage` is ``NOT_CHECKED``.

Non-finite numbers follow :mod:`mascore.jsonio` (NaN is ``null``, infinity
``"inf"``); files that hold ``"nan"`` (written before that rule) still load.
In memory the certificate, regulator and margin are records
(:class:`~design.lmi.Certificate`, :class:`RegulatorRecord`,
:class:`~design.margin.DelayMargin`), converted only by :func:`gains_to_dict`
and :func:`gains_from_dict`.

The control law is ``u_i = K1_i x_i + K2_i xi_i`` with ``K2_i = U_i - K1_i X_i``
(homogeneous scenarios: ``X = I, U = 0``, so ``K1 = K, K2 = -K``).
:func:`load_gains` refuses, with one line naming the field (exit 2), a file that
is malformed, was made from another scenario (hash), misses a follower or has
matrices of the wrong size.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from design.exceptions import GainsError
from design.lmi import Certificate
from design.margin import DelayMargin
from mascore import validators as val
from mascore.files import read_document
from mascore.jsonio import float_of, to_json

__all__ = ["AgentGains", "Gains", "Certificate", "RegulatorRecord", "DelayMargin",
           "DesignReport", "load_gains", "save_gains", "gains_to_dict", "gains_from_dict",
           "FORMAT", "VERSION", "STATUSES"]

FORMAT = "mas-gains"
VERSION = 1
STATUSES = ("CERTIFIED", "UNCERTIFIED")
AGENT_FLAGS = ("LSQ_APPROX",)


@dataclass(frozen=True)
class RegulatorRecord:
    """How ``(X, U)`` was obtained (see :class:`design.regulator.RegulatorSolution`).

    Attributes
    ----------
    residual : float
        Frobenius norm of the regulator equations' residual.
    rank, unknowns : int or None
        Rank of the vectorised system and its number of unknowns (None in the
        homogeneous case, where ``X = I, U = 0`` is not solved for).
    unique : bool
    note : str or None
        E.g. ``homogeneous: X = I, U = 0``.
    """

    residual: float
    rank: int | None = None
    unknowns: int | None = None
    unique: bool = True
    note: str | None = None

    def as_dict(self) -> dict:
        d = {"residual": self.residual, "rank": self.rank, "unknowns": self.unknowns,
             "unique": self.unique}
        if self.note is not None:
            d["note"] = self.note
        return d

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "regulator") -> "RegulatorRecord":
        val.table(d, where, ("residual", "rank", "unknowns", "unique", "note"), ("residual",),
                  error=GainsError)
        opt_int = lambda k: (None if d.get(k) is None  # noqa: E731
                             else val.integer(d[k], f"{where}.{k}", error=GainsError))
        return cls(residual=float_of(d["residual"], f"{where}.residual", error=GainsError),
                   rank=opt_int("rank"), unknowns=opt_int("unknowns"),
                   unique=val.boolean(d.get("unique", True), f"{where}.unique",
                                      error=GainsError),
                   note=None if d.get("note") is None else str(d["note"]))


@dataclass(frozen=True)
class DesignReport:
    """Timing and reuse figures of one :func:`design.api.design_scenario` call."""

    plant_types: int
    followers: int
    lmi_solves: int
    solve_seconds: dict
    total_seconds: float


@dataclass(frozen=True)
class AgentGains:
    """One follower's control law and where it came from.

    Attributes
    ----------
    id : int
    plant_key : str
        Equal for followers with identical ``(A, B)`` (one LMI solve).
    A, B : ndarray
        The plant the gain was designed for.
    K1, K2, X, U : ndarray
        ``p x n``, ``p x m``, ``n x m``, ``p x m``.
    status : str
        ``CERTIFIED`` or ``UNCERTIFIED`` (the LMI certificate).
    flags : tuple of str
        ``LSQ_APPROX`` when ``(X, U)`` is a least-squares approximation.
    certificate : design.lmi.Certificate or None
        The numbers behind the status (None: not recorded, e.g. hand-made gains).
    regulator : RegulatorRecord or None
        The regulator residual and rank.
    margin : design.margin.DelayMargin or None
        The exact constant-delay margin of the closed loop (None: not computed).
    """

    id: int
    plant_key: str
    A: np.ndarray
    B: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    X: np.ndarray
    U: np.ndarray
    status: str
    flags: tuple[str, ...] = ()
    certificate: Certificate | None = None
    regulator: RegulatorRecord | None = None
    margin: DelayMargin | None = None

    @property
    def certified(self) -> bool:
        """Certified LMI *and* exact regulator solution."""
        return self.status == "CERTIFIED" and "LSQ_APPROX" not in self.flags

    @property
    def coverage(self) -> str:
        """``certificate.delays.status``, or ``NOT_CHECKED`` when not recorded."""
        c = self.certificate
        return c.delays.status if c is not None and c.delays is not None else "NOT_CHECKED"

    @property
    def scenario_certified(self) -> bool:
        """Certified for the scenario's sampled input delays, with an exact regulator."""
        return self.coverage == "SCENARIO_CERTIFIED" and "LSQ_APPROX" not in self.flags

    @property
    def K(self) -> np.ndarray:
        return self.K1

    def u(self, x: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """The control law ``K1 x + K2 xi``."""
        return self.K1 @ x + self.K2 @ xi


@dataclass(frozen=True)
class Gains:
    """A whole scenario's gains (see the module docstring for the file layout)."""

    scenario_name: str
    scenario_hash: str
    mode: str
    design: dict
    agents: tuple[AgentGains, ...]
    flags: tuple[str, ...] = ()
    checks: tuple[dict, ...] = ()
    #: How the design went (timing, reuse); not part of the file.
    report: DesignReport | None = field(default=None, compare=False)

    def agent(self, i: int) -> AgentGains:
        for a in self.agents:
            if a.id == i:
                return a
        raise KeyError(f"no gains for follower {i}")

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.agents)

    @property
    def all_certified(self) -> bool:
        return all(a.certified for a in self.agents)

    @property
    def all_scenario_certified(self) -> bool:
        return all(a.scenario_certified for a in self.agents)


# ---------------------------------------------------------------------------
# (de)serialisation

def gains_to_dict(g: Gains) -> dict:
    """The JSON document of a :class:`Gains`."""
    rec = lambda r: r.as_dict() if r is not None else {}  # noqa: E731
    return to_json({
        "format": FORMAT, "version": VERSION,
        "scenario": {"name": g.scenario_name, "hash": g.scenario_hash, "mode": g.mode},
        "design": g.design, "flags": list(g.flags), "checks": list(g.checks),
        "agents": [{
            "id": a.id, "plant_key": a.plant_key, "A": a.A, "B": a.B,
            "K1": a.K1, "K2": a.K2, "X": a.X, "U": a.U, "status": a.status,
            "flags": list(a.flags), "certificate": rec(a.certificate),
            "regulator": rec(a.regulator), "margin": rec(a.margin),
        } for a in g.agents],
    })


def save_gains(g: Gains, path: str | Path) -> Path:
    """Write a gains file atomically (temporary file + rename)."""
    path = Path(path)
    text = json.dumps(gains_to_dict(g), indent=1, allow_nan=False) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as exc:
        raise GainsError(f"{path}: cannot write gains file ({exc.strerror})") from None
    return path


def _mat(v: Any, where: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    return val.matrix(v, where, rows, cols, error=GainsError)


_RULES = {int: val.integer, str: lambda v, f, error: val.string(v, f, nonempty=False, error=error),
          dict: val.table, list: val.array}


def _get(d: Mapping, key: str, where: str, typ: type) -> Any:
    """``d[key]`` checked by the rule of ``typ``; the field is ``where + key``."""
    val.table(d, where.rstrip("."), required=(key,), error=GainsError)
    return _RULES[typ](d[key], f"{where}{key}", error=GainsError)


def _record(a: Mapping, key: str, where: str, parse):
    """An agent's optional record: absent, null or ``{}`` is None."""
    v = a.get(key)
    return parse(v, f"{where}{key}") if v else None


def gains_from_dict(doc: Any, scenario=None, source: str = "gains") -> Gains:
    """Validate a gains document (against ``scenario`` if given).

    Raises
    ------
    GainsError
        One line naming the field.
    """
    if not isinstance(doc, dict):
        raise GainsError(f"{source}: not a JSON object")
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise GainsError(f"{source}: format must be {FORMAT!r}, got {fmt!r}")
    if doc.get("version") != VERSION:
        raise GainsError(f"{source}: unsupported version {doc.get('version')!r} "
                         f"(this reader: {VERSION})")
    sc = _get(doc, "scenario", "", dict)
    name = _get(sc, "name", "scenario.", str)
    h = _get(sc, "hash", "scenario.", str)
    mode = _get(sc, "mode", "scenario.", str)
    design = _get(doc, "design", "", dict)
    flags = tuple(_get(doc, "flags", "", list))
    checks = tuple(_get(doc, "checks", "", list))
    agents_doc = _get(doc, "agents", "", list)
    if scenario is not None and h != scenario.hash:
        raise GainsError(
            f"{source}: scenario.hash {h[:12]}... does not match scenario {scenario.name!r} "
            f"({scenario.hash[:12]}...); the gains were made from another scenario or "
            "parameters; re-run `design gains`")
    m = scenario.leader.n if scenario is not None else None
    agents: list[AgentGains] = []
    seen: set[int] = set()
    for k, a in enumerate(agents_doc):
        w = f"agents[{k}]."
        val.table(a, f"agents[{k}]", error=GainsError)
        aid = _get(a, "id", w, int)
        if aid in seen:
            raise GainsError(f"{w}id: duplicate follower {aid}")
        seen.add(aid)
        f = None
        if scenario is not None:
            try:
                f = scenario.follower(aid)
            except (KeyError, ValueError, IndexError):
                raise GainsError(f"{w}id: follower {aid} is not in scenario "
                                 f"{scenario.name!r}") from None
        n = f.n if f is not None else None
        p = f.p if f is not None else None
        A = _mat(a.get("A"), f"{w}A", n, n)
        n = A.shape[0]
        B = _mat(a.get("B"), f"{w}B", n, p)
        p = B.shape[1]
        K1 = _mat(a.get("K1"), f"{w}K1", p, n)
        X = _mat(a.get("X"), f"{w}X", n, m)
        m_i = X.shape[1]
        K2 = _mat(a.get("K2"), f"{w}K2", p, m_i)
        U = _mat(a.get("U"), f"{w}U", p, m_i)
        if f is not None and (not np.array_equal(A, f.A) or not np.array_equal(B, f.B)):
            raise GainsError(f"{w}A/B: plant differs from follower {aid} of the scenario")
        status = val.choice(_get(a, "status", w, str), f"{w}status", STATUSES, error=GainsError)
        aflags = [val.choice(fl, f"{w}flags[{j}]", AGENT_FLAGS, error=GainsError)
                  for j, fl in enumerate(_get(a, "flags", w, list))]
        if not np.allclose(K2, U - K1 @ X, rtol=1e-9, atol=1e-9):
            raise GainsError(f"{w}K2: inconsistent with U - K1 X")
        agents.append(AgentGains(
            id=aid, plant_key=str(a.get("plant_key", "")), A=A, B=B, K1=K1, K2=K2, X=X, U=U,
            status=status, flags=tuple(aflags),
            certificate=_record(a, "certificate", w,
                                lambda v, f: Certificate.from_dict(v, f, GainsError)),
            regulator=_record(a, "regulator", w, RegulatorRecord.from_dict),
            margin=_record(a, "margin", w, lambda v, f: DelayMargin.from_dict(v, f, GainsError))))
    if scenario is not None:
        missing = [i for i in scenario.ids if i not in seen]
        if missing:
            raise GainsError(f"{source}: agents: no gains for follower(s) "
                             f"{', '.join(map(str, missing))}")
    if not agents:
        raise GainsError(f"{source}: agents: empty")
    return Gains(scenario_name=name, scenario_hash=h, mode=mode, design=design,
                 agents=tuple(agents), flags=flags, checks=checks)


def load_gains(path: str | Path, scenario=None) -> Gains:
    """Read and validate a gains file.

    Parameters
    ----------
    path : path-like
    scenario : scenario.Scenario, optional
        When given, the file must have been made from it (hash), cover every
        follower and have matching dimensions.

    Raises
    ------
    GainsError
        One line naming the field (exit code 2).
    """
    path = Path(path)
    doc = read_document(path, "json", "gains file", GainsError)
    return gains_from_dict(doc, scenario, source=str(path))

