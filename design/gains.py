"""The gains file: what ``design gains`` writes and ``agentd`` reads.

JSON, versioned::

    {"format": "mas-gains", "version": 1,
     "scenario": {"name": ..., "hash": ..., "mode": ...},
     "design": {algorithm, tau_bar, tau_hat, delta, varepsilon, chi, solver,
                least_squares, best_effort, margin, cert_margin},
     "flags": [...],                  # e.g. "ASSUMPTION5_VIOLATED"
     "checks": [{"name", "ok", "message"}, ...],
     "agents": [{"id", "plant_key", "A", "B", "K1", "K2", "X", "U",
                 "status": "CERTIFIED" | "UNCERTIFIED", "flags": ["LSQ_APPROX"?],
                 "certificate": {...}, "regulator": {...}, "margin": {...}}, ...]}

The control law is ``u_i = K1_i x_i + K2_i xi_i`` with ``K2_i = U_i - K1_i X_i``
(homogeneous scenarios: ``X = I, U = 0``, so ``K1 = K, K2 = -K``).
:func:`load_gains` refuses, with one line naming the field (exit 2), a file that
is malformed, was made from another scenario (hash), misses a follower or has
matrices of the wrong size.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from design.exceptions import GainsError
from mascore.files import read_document

__all__ = ["AgentGains", "Gains", "load_gains", "save_gains", "gains_to_dict",
           "gains_from_dict", "FORMAT", "VERSION", "STATUSES"]

FORMAT = "mas-gains"
VERSION = 1
STATUSES = ("CERTIFIED", "UNCERTIFIED")
AGENT_FLAGS = ("LSQ_APPROX",)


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
    certificate, regulator, margin : dict
        The numbers behind the status (see :class:`design.lmi.Certificate`),
        the regulator residual/rank, and the exact constant-delay margin.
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
    certificate: dict = field(default_factory=dict)
    regulator: dict = field(default_factory=dict)
    margin: dict = field(default_factory=dict)

    @property
    def certified(self) -> bool:
        """Certified LMI *and* exact regulator solution."""
        return self.status == "CERTIFIED" and "LSQ_APPROX" not in self.flags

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


# ---------------------------------------------------------------------------
# (de)serialisation

def _clean(x: Any) -> Any:
    """JSON-safe: arrays to lists, non-finite floats to strings."""
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        if math.isfinite(x):
            return x
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def gains_to_dict(g: Gains) -> dict:
    """The JSON document of a :class:`Gains`."""
    return _clean({
        "format": FORMAT, "version": VERSION,
        "scenario": {"name": g.scenario_name, "hash": g.scenario_hash, "mode": g.mode},
        "design": g.design, "flags": list(g.flags), "checks": list(g.checks),
        "agents": [{
            "id": a.id, "plant_key": a.plant_key, "A": a.A, "B": a.B,
            "K1": a.K1, "K2": a.K2, "X": a.X, "U": a.U, "status": a.status,
            "flags": list(a.flags), "certificate": a.certificate, "regulator": a.regulator,
            "margin": a.margin,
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
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        raise GainsError(f"{where}: must be a non-empty matrix (list of rows)")
    if len({len(r) for r in v}) != 1:
        raise GainsError(f"{where}: rows of unequal length")
    for r in v:
        for x in r:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise GainsError(f"{where}: entries must be finite numbers, got {x!r}")
    a = np.array(v, dtype=float)
    if (rows is not None and a.shape[0] != rows) or (cols is not None and a.shape[1] != cols):
        raise GainsError(f"{where}: expected {rows if rows is not None else '?'}x"
                         f"{cols if cols is not None else '?'}, got {a.shape[0]}x{a.shape[1]}")
    return a


def _get(d: dict, key: str, where: str, typ: type | tuple[type, ...]) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise GainsError(f"{where}{key}: missing")
    v = d[key]
    if not isinstance(v, typ) or (isinstance(v, bool) and typ is int):
        raise GainsError(f"{where}{key}: wrong type {type(v).__name__}")
    return v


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
        if not isinstance(a, dict):
            raise GainsError(f"agents[{k}]: must be an object")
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
        status = _get(a, "status", w, str)
        if status not in STATUSES:
            raise GainsError(f"{w}status: must be one of {', '.join(STATUSES)}, got {status!r}")
        aflags = _get(a, "flags", w, list)
        for fl in aflags:
            if fl not in AGENT_FLAGS:
                raise GainsError(f"{w}flags: unknown flag {fl!r}")
        if not np.allclose(K2, U - K1 @ X, rtol=1e-9, atol=1e-9):
            raise GainsError(f"{w}K2: inconsistent with U - K1 X")
        agents.append(AgentGains(
            id=aid, plant_key=str(a.get("plant_key", "")), A=A, B=B, K1=K1, K2=K2, X=X, U=U,
            status=status, flags=tuple(aflags), certificate=dict(a.get("certificate") or {}),
            regulator=dict(a.get("regulator") or {}), margin=dict(a.get("margin") or {})))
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
    scenario : design.scenario.Scenario, optional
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

