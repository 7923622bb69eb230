"""The scenario's records: frozen dataclasses, arrays in, no I/O.

:mod:`scenario` validates a scenario file into these records (and
re-exports them); everything downstream (checks, LMIs, agents, netem's
scenario view) reads only the records.  ``Scenario.hash`` identifies the
design-relevant content: a gains file stores it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["Disturbance", "Leader", "Follower", "Edge", "DesignParams", "ObserverParams",
           "RuntimeParams", "Supervision", "RESTART_POLICIES", "Scenario"]


# --------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class Disturbance:
    """``v(t) = sum_k vectors[k] * sin(omegas[k] t + phases[k])`` on [start, stop)."""

    start: float
    stop: float
    vectors: np.ndarray  # (k, n)
    omegas: np.ndarray  # (k,)
    phases: np.ndarray  # (k,)

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop

    def value(self, t: float) -> np.ndarray:
        if not self.active(t):
            return np.zeros(self.vectors.shape[1])
        return self.vectors.T @ np.sin(self.omegas * t + self.phases)


@dataclass(frozen=True)
class Leader:
    A: np.ndarray
    C: np.ndarray
    x0: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def q(self) -> int:
        return self.C.shape[0]


@dataclass(frozen=True)
class Follower:
    id: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    disturbance: Disturbance | None = None

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.B.shape[1]

    @property
    def q(self) -> int:
        return self.C.shape[0]

    @property
    def plant_key(self) -> str:
        """Equal for followers with identical (A, B): their LMIs are solved once."""
        return _digest({"A": self.A, "B": self.B})[:16]


@dataclass(frozen=True)
class Edge:
    src: int
    dst: int
    weight: float = 1.0


@dataclass(frozen=True)
class DesignParams:
    algorithm: int = 1
    tau_bar: float = 0.9
    tau_hat: float = 0.8
    delta: float = 0.1
    varepsilon: float = 0.3
    chi: float | None = None
    solver: str = "CLARABEL"
    least_squares: bool = False


@dataclass(frozen=True)
class ObserverParams:
    epsilon: float = 0.3


#: Restart policies of a run's processes (docs/faults.md).
RESTART_POLICIES = ("never", "on-failure", "always")


@dataclass(frozen=True)
class Supervision:
    """``[runtime.supervision]``: how run_cluster restarts a process that exits.

    ``agents``, ``netem``, ``router``, ``monitor``: a policy of
    :data:`RESTART_POLICIES`; ``limit`` restarts per process before the run
    gives up; the first restart waits ``backoff`` wall seconds, each next one
    twice as long, at most ``backoff_max``; restarts older than ``window``
    wall seconds no longer count towards ``limit`` (OTP's intensity and period;
    ``inf``: every restart counts).  ``watchdog``: wall seconds without a
    heartbeat of a running process before it is declared hung, SIGKILLed and
    restarted per its policy (0: off); ``startup_timeout``: wall seconds a
    restarted process has to reach its running phase (a slow cold start is not
    a hang).
    """

    agents: str = "on-failure"
    netem: str = "on-failure"
    router: str = "on-failure"
    monitor: str = "never"
    limit: int = 5
    backoff: float = 0.5
    backoff_max: float = 8.0
    window: float = float("inf")
    watchdog: float = 1.0
    startup_timeout: float = 120.0


@dataclass(frozen=True)
class RuntimeParams:
    """``[runtime]``.

    ``checkpoint_period``: scenario seconds between an agent's checkpoints;
    ``max_age``: scenario seconds past which a held in-link sample is flagged
    ``stale`` (None: per link, its largest delay over the run plus one second).
    ``publication``: ``aligned`` (every agent publishes on the ticks
    ``k % publish_every == 0``) or ``staggered`` (agent ``i`` on the ticks
    ``k % publish_every == i % publish_every``).
    """

    duration: float = 400.0
    tick_hz: float = 200.0
    publish_hz: float = 100.0
    phases: tuple[float, ...] = (0.0, 400.0)
    checkpoint_period: float = 1.0
    max_age: float | None = None
    supervision: Supervision = field(default_factory=Supervision)
    publication: str = "aligned"


@dataclass(frozen=True)
class Scenario:
    name: str
    mode: str
    seed: int
    leader: Leader
    followers: tuple[Follower, ...]
    edges: tuple[Edge, ...]
    links: tuple[Any, ...]  # scenario.links.LinkSpec
    design: DesignParams = field(default_factory=DesignParams)
    observer: ObserverParams = field(default_factory=ObserverParams)
    runtime: RuntimeParams = field(default_factory=RuntimeParams)
    faults: tuple[Any, ...] = ()  # scenario.faults.Fault, checked against links and agents
    source: Path | None = None
    #: The mapping it was parsed from (what :func:`scenario.replace` derives from), and the
    #: directory its relative trace files were read from.
    document: Mapping[str, Any] | None = field(default=None, compare=False, repr=False)
    base_dir: Path | None = field(default=None, compare=False, repr=False)

    # -- lookup ------------------------------------------------------------
    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(f.id for f in self.followers)

    @property
    def N(self) -> int:
        return len(self.followers)

    def follower(self, i: int) -> Follower:
        for f in self.followers:
            if f.id == i:
                return f
        raise KeyError(f"agent {i} is not a follower of scenario {self.name!r}")

    def in_neighbors(self, i: int) -> tuple[tuple[int, float], ...]:
        return tuple((e.src, e.weight) for e in self.edges if e.dst == i)

    def link(self, kind: str, src: int, dst: int):
        for lk in self.links:
            if lk.kind == kind and lk.src == src and lk.dst == dst:
                return lk
        raise KeyError(f"no {kind} link {src}->{dst} in scenario {self.name!r}")

    # -- graph matrices ----------------------------------------------------
    def _index(self) -> dict[int, int]:
        idx = {0: 0}
        idx.update({fid: k + 1 for k, fid in enumerate(self.ids)})
        return idx

    def adjacency(self) -> np.ndarray:
        """(N+1)x(N+1), ``a[i, j]`` = weight of edge j -> i; index 0 is the leader."""
        idx = self._index()
        a = np.zeros((self.N + 1, self.N + 1))
        for e in self.edges:
            a[idx[e.dst], idx[e.src]] += e.weight
        return a

    def laplacian(self) -> np.ndarray:
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a

    def L1(self) -> np.ndarray:
        return self.laplacian()[1:, 1:]

    def L2(self) -> np.ndarray:
        return self.laplacian()[1:, :1]

    # -- identity ----------------------------------------------------------
    @property
    def hash(self) -> str:
        """sha256 of the design-relevant content (what a gains file depends on)."""
        return _digest(self._design_content())

    def _design_content(self) -> dict:
        return {
            "mode": self.mode,
            "leader": {"A": self.leader.A, "C": self.leader.C},
            "followers": [
                {"id": f.id, "A": f.A, "B": f.B, "C": f.C} for f in self.followers
            ],
            "edges": [[e.src, e.dst, e.weight] for e in self.edges],
            "design": dataclasses.asdict(self.design),
            "observer": dataclasses.asdict(self.observer),
        }

    def replace(self, **changes) -> "Scenario":
        """The record with fields replaced, unchecked (the delay transforms of design).

        The result keeps no document: it no longer says what the file said, so
        :func:`scenario.replace` refuses to derive from it.  Derive by field path
        (:func:`scenario.replace`) where the result must be validated.
        """
        changes.setdefault("document", None)
        return dataclasses.replace(self, **changes)

    def with_design(self, **changes) -> "Scenario":
        """The design parameters replaced (command-line overrides), in the document too."""
        doc = self.document
        if doc is not None:
            d = {**doc.get("design", {}), **changes}
            doc = {**doc, "design": {k: v for k, v in d.items() if v is not None}}
        return dataclasses.replace(self, design=dataclasses.replace(self.design, **changes),
                                   document=doc)


def _canon(obj):
    if isinstance(obj, np.ndarray):
        return [_canon(v) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in sorted(obj.items())}
    if isinstance(obj, float):
        return float(repr(obj)) if math.isfinite(obj) else repr(obj)
    return obj


def _digest(obj) -> str:
    text = json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
